# lerobot-dfx sweep --experiment=configs/experiments/builtin_compare.yaml --jobs=2
# lerobot-dfx claims --spec=configs/claims.yaml        (regenerates docs/results/builtin_compare/ and claims.md)
# The paper's main comparison on the built-in task, 10 paired seeds per method: one learner for every method (the
# default DSRL-NA learner: its updates do not depend on the exploration, tests/test_fair_learner.py), the same
# initial networks and evaluation episodes per seed. 12k env steps (the main job's curves rise within it; 24k
# mostly adds the plateau), an evaluation every 2k over 100 episodes of the stochastic actor (the reference's metric).
name: builtin_compare
output_dir: outputs/sweeps/builtin_compare
tasks:
  two_route:
    base.path: outputs/bases/two_route   # made by the README's main job (or lerobot-dfx demos + pretrain)
presets:
  - vanilla              # DSRL-NA: one actor sample, executed
  - dfexpense            # M=3 (1 BC-SR + 2 actor), K=10, alpha=0.5, min, fleet normalization, argmax
  - maxq                 # alpha=0, no BC-SR
  - maxq_bcsr            # alpha=0, with the BC-SR candidate
  - e3b_state            # same candidates, scored v_bar + alpha * elliptical bonus of the predicted next state
  - plan2explore         # same candidates, the most uncertain under a 5-model dynamics ensemble
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
common:
  total_env_steps: 12000
  eval_every: 2000
  eval_episodes: 100
  eval_modes: [stochastic]
