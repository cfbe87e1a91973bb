# lerobot-dfx pretrain --config_path=configs/builtin/pretrain.yaml
# The built-in base: a CPU-sized LeRobot DiffusionPolicy (conv U-Net 32/64, horizon 8, chunk 4, DDIM 8 steps).
dataset:
  repo_id: local/two_route
  root: outputs/demos/two_route
model:
  type: diffusion
  n_obs_steps: 2
  horizon: 8
  n_action_steps: 4
  down_dims: [32, 64]
  diffusion_step_embed_dim: 32
  num_train_timesteps: 20
  num_inference_steps: 8
output_dir: outputs/bases/two_route
steps: 3000
batch_size: 128
lr: 0.001
seed: 0
