# lerobot-dfx pretrain --config_path=configs/builtin/pretrain_flow.yaml
# A flow-matching base on the built-in task (Euler integration, 10 steps as in the paper's Tool Hang base).
dataset:
  repo_id: local/two_route
  root: outputs/demos/two_route
model:
  type: flow
  n_obs_steps: 2
  horizon: 8
  n_action_steps: 4
  down_dims: [32, 64]
  diffusion_step_embed_dim: 32
  num_inference_steps: 10
output_dir: outputs/bases/two_route_flow
steps: 3000
batch_size: 128
lr: 0.001
seed: 0
