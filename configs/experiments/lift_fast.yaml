# lerobot-dfx sweep --experiment=configs/experiments/lift_fast.yaml --jobs=1 --order=seeds
# lerobot-dfx report --runs=outputs/sweeps/lift_fast --out=docs/results/lift_fast --copy_runs=true
# Issue 27: the faster Lift learner against the exact one before it may become the Lift config, 3 paired seeds of
# DF-ExpEnse each, the committed Lift CPU config on the pinned base with lift_compare's curve settings (100
# episodes at each of 7 points, no held-out evaluation):
# - exact: the config as it is (the TD target's a' through the base in every gradient step), run on this code too:
#   lift_compare's dfexpense runs (3484b35) batch their evaluations' base calls otherwise (envs now decide
#   together), so their episodes do not pair with these;
# - capped: the kept a' (td_bootstrap refreshed, 22 rows remade in each collection call) with its age capped at 500
#   learner updates (~1/6 of a run's 3,252): older rows of a batch go through the base (td_exact_frac);
# - capped_overlap: the same with the learner's rounds beside the env steps (--overlap_learning: a decision's actor
#   one round behind).
# ~20-32 min a run alone on 2 cores: 9 runs ~3-5 CPU-hours.
name: lift_fast
output_dir: outputs/sweeps/lift_fast
tasks:
  robomimic_lift:
    config_path: configs/dsrl/lift_cpu.yaml
    final_eval_episodes: 0
    eval_episodes: 100
    base.path: docs/results/lift_compare/base
presets: [dfexpense]
variants:
  exact: {}
  capped:
    algorithm: {td_bootstrap: refreshed, refresh_max_age: 500}
  capped_overlap:
    algorithm: {td_bootstrap: refreshed, refresh_max_age: 500}
    overlap_learning: true
seeds: [0, 1, 2]
