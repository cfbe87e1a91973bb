# lerobot-dfx sweep --experiment=configs/experiments/can_compare.yaml --jobs=1 --order=seeds
# The comparison on RoboMimic Can, where the paper says methods separate: vanilla, dfexpense and maxq, 3 paired
# seeds, on the pinned zoo Can base (docs/results/can_compare/base: 0.24 over 100 episodes) with the Can CPU config
# (configs/dsrl/can_cpu.yaml: Lift's learner, a first-try budget of 30k env steps). Whether the best method clearly
# rises within it is the first thing to measure (docs/results/can_compare/README.md); ~30-40 min per run alone.
name: can_compare
output_dir: outputs/sweeps/can_compare
tasks:
  robomimic_can:
    config_path: configs/dsrl/can_cpu.yaml
    final_eval_episodes: 0  # the curves are compared, not the kept policies: no held-out evaluations (~5-10 min a run)
    eval_episodes: 100  # every curve point on 100 episodes, compared point by point (the config file sets 50)
presets: [vanilla, dfexpense, maxq]
seeds: [0, 1, 2]
