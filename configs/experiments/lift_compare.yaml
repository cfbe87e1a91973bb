# lerobot-dfx sweep --experiment=configs/experiments/lift_compare.yaml --jobs=1 --order=seeds
# lerobot-dfx claims --spec=configs/claims.yaml        (regenerates docs/results/lift_compare/ and claims.md)
# The main comparison on RoboMimic Lift with the committed Lift CPU config (configs/dsrl/lift_cpu.yaml: 30k env
# steps, 100 stochastic-eval episodes every 5k, stored distillation pairs and the exact TD target: one learner for
# every method), 5 paired seeds of vanilla, maxq and dfexpense. The base is pinned: the zoo Lift base made once
# and committed with its hash and its own 100-episode evaluation (docs/results/lift_compare/base/, README there);
# re-made bases have scored 0.33-0.66. A run takes ~15.5 min alone on the 2 cores of an AVX-512 EPYC (25-30 min on
# the machine of earlier days): 15 runs ~4-7.5 CPU-hours. eval_episodes is pinned at 100: the config file sets 50.
name: lift_compare
output_dir: outputs/sweeps/lift_compare
tasks:
  robomimic_lift:
    config_path: configs/dsrl/lift_cpu.yaml
    final_eval_episodes: 0  # the curves are compared, not the kept policies: no held-out evaluations (~5-10 min a run)
    eval_episodes: 100  # every curve point on 100 episodes, compared point by point (the config file sets 50)
    base.path: docs/results/lift_compare/base
presets: [vanilla, dfexpense, maxq]
seeds: [0, 1, 2, 3, 4]
