# lerobot-dfx pretrain --config_path=configs/zoo/pretrain_robomimic_can.yaml
# Can base: the CPU-sized LeRobot DiffusionPolicy (conv U-Net 32/64, horizon 8, chunk 4, DDIM 8 steps) on the
# 100 scripted-expert demos of configs/zoo/demos_robomimic_can.yaml.
dataset:
  repo_id: local/robomimic_can
  root: outputs/demos/robomimic_can
model:
  type: diffusion
  n_obs_steps: 2
  horizon: 8
  n_action_steps: 4
  down_dims: [32, 64]
  diffusion_step_embed_dim: 32
  num_train_timesteps: 20
  num_inference_steps: 8
output_dir: outputs/bases/robomimic_can
steps: 3000
batch_size: 128
lr: 0.001
seed: 0
log_every: 250
