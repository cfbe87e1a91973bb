# lerobot-dfx sweep --experiment=configs/experiments/lift_resfit.yaml --jobs=1 --order=seeds
# ResFiT where a residual can matter: Lift from the pinned base (0.34), dfexpense vs vanilla, 5 paired seeds (the
# verdict rule's), with the reference's units converted (configs/resfit/lift_cpu.yaml, docs/resfit_units.md).
# Seeds 0-2 ran on 2026-12-24 from a worktree of f8fab73 (docs/results/lift_resfit/); seeds 3-4 come from the same
# code: --only=s3 / --only=s4.
name: lift_resfit
output_dir: outputs/sweeps/lift_resfit
tasks:
  robomimic_lift:
    config_path: configs/resfit/lift_cpu.yaml
    final_eval_episodes: 0  # the curves are compared, not the kept policies: no held-out evaluations (~5-10 min a run)
    eval_episodes: 100  # every curve point on 100 episodes, compared point by point (the config file sets 50)
presets: [vanilla, dfexpense]
seeds: [0, 1, 2, 3, 4]
