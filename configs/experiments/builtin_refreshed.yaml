# lerobot-dfx sweep --experiment=configs/experiments/builtin_refreshed.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_refreshed --out=docs/results/builtin_refreshed --copy_runs=true
# Issue 13: the main job (DSRL-NA + DF-ExpEnse, configs/builtin/finetune.yaml, 24k env steps, evaluation every 4k
# over 100 episodes in both policy modes) with the learner that calls no base in an update (`refreshed`: the TD
# target's a' kept per replay row, 8 rows remade in each collection base call, agents/bootstrap.py; distillation
# pairs stored per row) against the paper-exact learner (`exact`: a' and the distillation pairs drawn fresh through
# the base in every update, the default), on the same seeds; `refreshed_fresh_pairs` keeps the a' and draws the
# distillation's pairs fresh (which half costs learning).
name: builtin_refreshed
output_dir: outputs/sweeps/builtin_refreshed
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense
variants:
  refreshed:
    algorithm: {distill_source: stored, pairs_per_row: 4, td_bootstrap: refreshed, refresh_rows: 8}
  exact:
    algorithm: {distill_source: base, td_bootstrap: action_critic}
  refreshed_fresh_pairs:  # which half costs learning: the kept a' alone, the distillation's pairs fresh
    algorithm: {distill_source: base, td_bootstrap: refreshed, refresh_rows: 8}
seeds: [0, 1, 2]
common:
  total_env_steps: 24000
  eval_every: 4000
  eval_episodes: 100
