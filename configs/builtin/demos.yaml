# lerobot-dfx demos --config_path=configs/builtin/demos.yaml
task: two_route
num_episodes: 200
output_dir: outputs/demos/two_route
repo_id: local/two_route
seed: 0
