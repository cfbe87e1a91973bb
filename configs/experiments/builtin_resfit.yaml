# lerobot-dfx sweep --experiment=configs/experiments/builtin_resfit.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_resfit --out=docs/results/builtin_resfit
# ResFiT on the built-in task (configs/resfit/builtin.yaml: 24k env steps, eval over 100 episodes every 4k, 50/50
# demo mixing): dfexpense vs vanilla vs maxq, 3 seeds.
name: builtin_resfit
output_dir: outputs/sweeps/builtin_resfit
tasks:
  two_route: {config_path: configs/resfit/builtin.yaml, base.path: outputs/bases/two_route}
presets: [dfexpense, vanilla, maxq]
seeds: [0, 1, 2]
