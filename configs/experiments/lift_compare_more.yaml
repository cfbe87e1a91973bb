# lerobot-dfx sweep --experiment=configs/experiments/lift_compare_more.yaml --jobs=1 --order=seeds
# Lift's other methods and ablations, seeds 2-4 of lift_compare.yaml (the same run folder: each pairs with those
# seeds' vanilla / dfexpense runs), the same config and pinned base: Max-Q with BC-SR, E3B-State, Plan2Explore,
# DF-ExpEnse without BC-SR and with per-agent normalization. 15 runs ~7.5 CPU-hours.
name: lift_compare_more
output_dir: outputs/sweeps/lift_compare
tasks:
  robomimic_lift:
    config_path: configs/dsrl/lift_cpu.yaml
    final_eval_episodes: 0  # the curves are compared, not the kept policies: no held-out evaluations (~5-10 min a run)
    eval_episodes: 100  # every curve point on 100 episodes, compared point by point (the config file sets 50)
    base.path: docs/results/lift_compare/base
presets: [maxq_bcsr, e3b_state, plan2explore, dfexpense_nobcsr, dfexpense_isolated]
# Seeds 2-4: their vanilla / dfexpense / maxq runs were made on the AVX2 machine these runs use, so step 0 pairs
# exactly (seeds 0-1 ran on an AVX-512 machine, whose kernels round differently: docs/results/README.md).
seeds: [2, 3, 4]
