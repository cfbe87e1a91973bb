# lerobot-dfx sweep --experiment=configs/experiments/can_compare_60k.yaml --jobs=1 --order=seeds
# can_compare.yaml with twice the budget: within 30k env steps no method rose clearly on Can
# (docs/results/can_compare/README.md). The same run folders: each finished 30k run is extended from its 30k
# checkpoint to 60k (sweep's `extend`: its rows up to 30k kept, its 30k summary set aside as summary_30000.json),
# so every curve's first half is the committed 30k run's and each run costs another ~30-40 min alone; a run not
# made yet runs from scratch to 60k. Every method resumes at the same point (episodes in flight at 30k restart),
# so the runs stay paired. Once extended, can_compare.yaml reads them as changed (their budget is 60k now).
name: can_compare_60k
output_dir: outputs/sweeps/can_compare
tasks:
  robomimic_can:
    config_path: configs/dsrl/can_cpu.yaml
    final_eval_episodes: 0
    eval_episodes: 100
    total_env_steps: 60000
presets: [vanilla, dfexpense, maxq]
seeds: [0, 1, 2]
