# lerobot-dfx sweep --experiment=configs/experiments/builtin_main.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin --out=docs/results/builtin     (with builtin_ablations.yaml)
# The paper's main comparison on the built-in task (DSRL-NA, the default CPU config of `lerobot-dfx finetune`),
# with an 8k-env-step budget (the default main job runs 24k): 5 methods x 3 seeds fit 2 cores in ~40 min.
name: builtin_main
output_dir: outputs/sweeps/builtin/main
tasks:
  two_route:
    base.path: outputs/bases/two_route   # made by the README's main job (or lerobot-dfx demos + pretrain)
presets:
  - dfexpense            # M=3 (1 BC-SR + 2 actor), K=10, alpha=0.5, min, fleet normalization, argmax
  - vanilla              # DSRL-NA: one actor sample, executed
  - maxq                 # alpha=0, no BC-SR
  - e3b_state            # same candidates, scored v_bar + alpha * elliptical bonus of the predicted next state
  - plan2explore         # same candidates, the most uncertain under a 5-model dynamics ensemble
seeds: [0, 1, 2]
common:
  total_env_steps: 8000
  eval_every: 2000
  eval_episodes: 100
