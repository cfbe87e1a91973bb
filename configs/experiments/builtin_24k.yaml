# lerobot-dfx sweep --experiment=configs/experiments/builtin_24k.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_24k --out=docs/results/builtin_main
# DF-ExpEnse vs vanilla DSRL-NA on the built-in task with the main job's own config (24k env steps, eval over 100
# episodes every 4k), 3 seeds: the README's first result.
name: builtin_24k
output_dir: outputs/sweeps/builtin_24k
tasks:
  two_route: {base.path: outputs/bases/two_route}
presets: [dfexpense, vanilla]
seeds: [0, 1, 2]
