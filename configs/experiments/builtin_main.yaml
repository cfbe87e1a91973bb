# lerobot-dfx sweep --experiment=configs/experiments/builtin_main.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_main --out=docs/results/builtin_main
# The paper's main comparison and its BC-SR and fleet-normalization ablations on the built-in task (DSRL-NA, the
# default CPU config of `lerobot-dfx finetune`), with a 12k-env-step budget: 3 seeds x 7 methods on 2 cores.
name: builtin_main
output_dir: outputs/sweeps/builtin_main
tasks:
  two_route:
    base.path: outputs/bases/two_route   # made by the README's main job (or lerobot-dfx demos + pretrain)
presets:
  - dfexpense            # M=3 (1 BC-SR + 2 actor), K=10, alpha=0.5, min, fleet normalization, argmax
  - vanilla              # DSRL-NA: one actor sample, executed
  - maxq                 # alpha=0, no BC-SR
  - e3b_state            # same candidates, scored v_bar + alpha * elliptical bonus of the predicted next state
  - plan2explore         # same candidates, the most uncertain under a 5-model dynamics ensemble
  - dfexpense_nobcsr     # ablation: BC-SR off (3 actor samples)
  - dfexpense_isolated   # ablation: each agent normalizes over its own candidates only
seeds: [0, 1, 2]
common:
  total_env_steps: 12000
  eval_every: 4000
  eval_episodes: 100
