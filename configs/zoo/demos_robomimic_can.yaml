# lerobot-dfx demos --config_path=configs/zoo/demos_robomimic_can.yaml
# Scripted PickPlaceCan expert (lerobot_dfx/envs/robosuite_experts.py): two grasp yaws 90 deg apart x two carry
# routes (robot side / far side of the table), Gaussian action noise, jittered waypoints.
task: robomimic_can
num_episodes: 100
output_dir: outputs/demos/robomimic_can
repo_id: local/robomimic_can
seed: 0
