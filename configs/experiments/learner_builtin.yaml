# lerobot-dfx sweep --experiment=configs/experiments/learner_builtin.yaml --jobs=1
# lerobot-dfx report --runs=outputs/sweeps/learner_builtin --out=docs/results/learner_builtin
# Issue 13's learner comparison on the built-in task, the main job's config (DSRL-NA + DF-ExpEnse, CPU-sized)
# at 12k env steps: the paper-exact learner (fresh distillation pairs through the base, TD through Q^A o base),
# stored distillation pairs (exact targets, P = 4 pairs per row made in the collection's base call), and stored
# pairs + the TD target bootstrapped through Q^W (the approximation), and the exact learner with a random pair of
# target heads in the TD min (target_heads 2), and the exact learner without the entropy in the TD target
# (backup_entropy false), on the same seeds.
name: learner_builtin
output_dir: outputs/sweeps/learner_builtin
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense
variants:
  exact:
    algorithm: {distill_source: base, td_bootstrap: action_critic}
  stored:
    algorithm: {distill_source: stored, pairs_per_row: 4, td_bootstrap: action_critic}
  approx:
    algorithm: {distill_source: stored, pairs_per_row: 4, td_bootstrap: noise_critic}
  heads2:  # the exact learner with REDQ's random pair of target heads instead of the min over all K = 10
    algorithm: {distill_source: base, td_bootstrap: action_critic, target_heads: 2}
  nobackup:  # the exact learner without the entropy bonus in the TD target (backup_entropy false)
    algorithm: {distill_source: base, td_bootstrap: action_critic, backup_entropy: false}
seeds: [0, 1, 2]
common:
  total_env_steps: 12000
  eval_every: 2000
  eval_episodes: 100
