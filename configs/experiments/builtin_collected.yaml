# lerobot-dfx sweep --experiment=configs/experiments/builtin_collected.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_collected --out=docs/results/builtin_collected --copy_runs=true
# Issue 13: the main job (DSRL-NA + DF-ExpEnse, configs/builtin/finetune.yaml, 24k env steps, evaluation every 4k
# over 100 episodes in both policy modes), three learners on the same seeds and the same code:
# `exact` (the default: a' and the distillation's pairs fresh through the base in every update), and two that call
# no base in an update: the TD target's a' kept per row (`td_bootstrap: refreshed`) and the distillation on the
# pairs the collection's base call computes anyway, each decision's M candidates (w, pi_dp(s, w))
# (`distill_source: collected`), alone (`collected`) or with 4 N(0, I) pairs made per row (`collected_paired`).
name: builtin_collected
output_dir: outputs/sweeps/builtin_collected
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense
variants:
  exact:
    algorithm: {distill_source: base, td_bootstrap: action_critic}
  collected:
    algorithm: {distill_source: collected, pairs_per_row: 0, td_bootstrap: refreshed, refresh_rows: 8}
  collected_paired:
    algorithm: {distill_source: collected, pairs_per_row: 4, td_bootstrap: refreshed, refresh_rows: 8}
seeds: [0, 1, 2]
common:
  total_env_steps: 24000
  eval_every: 4000
  eval_episodes: 100
