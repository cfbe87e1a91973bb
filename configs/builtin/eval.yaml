# lerobot-dfx eval --config_path=configs/builtin/eval.yaml
policy:
  path: outputs/bases/two_route
task: two_route
episodes: 200
n_envs: 8
seed: 1000
output: outputs/eval/two_route_base.json
