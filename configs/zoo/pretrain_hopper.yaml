# lerobot-dfx pretrain --config_path=configs/zoo/pretrain_hopper.yaml
# The hopper base of docs/zoo_locomotion.md: the built-in CPU-sized LeRobot DiffusionPolicy (conv U-Net 32/64,
# horizon 8, chunk 4, DDIM 8 steps) cloned from 50 "medium" SAC demos recorded by scripts/make_locomotion_demos.py.
# Same values as `lerobot-dfx pretrain --dataset.repo_id=local/hopper --dataset.root=outputs/demos/hopper
# --output_dir=outputs/bases/hopper` (all other options at their defaults).
dataset:
  repo_id: local/hopper
  root: outputs/demos/hopper
model:
  type: diffusion
  n_obs_steps: 2
  horizon: 8
  n_action_steps: 4
  down_dims: [32, 64]
  kernel_size: 5
  n_groups: 8
  diffusion_step_embed_dim: 32
  num_train_timesteps: 20
  num_inference_steps: 8
output_dir: outputs/bases/hopper
steps: 3000
batch_size: 128
lr: 0.001
warmup_steps: 200
weight_decay: 1.0e-06
seed: 0
log_every: 500
device: cpu
