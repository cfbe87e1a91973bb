# lerobot-dfx demos --config_path=configs/zoo/demos_robomimic_lift.yaml
# Scripted Lift expert (lerobot_dfx/envs/robosuite_experts.py): two grasp yaws 90 deg apart, Gaussian action noise.
task: robomimic_lift
num_episodes: 100
output_dir: outputs/demos/robomimic_lift
repo_id: local/robomimic_lift
seed: 0
