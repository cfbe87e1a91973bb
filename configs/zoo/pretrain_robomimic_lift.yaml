# lerobot-dfx pretrain --config_path=configs/zoo/pretrain_robomimic_lift.yaml
# Lift base: the CPU-sized LeRobot DiffusionPolicy (conv U-Net 32/64, horizon 8, chunk 4, DDIM 8 steps) on the
# 100 scripted-expert demos of configs/zoo/demos_robomimic_lift.yaml. Deliberately under-trained (850 steps: 0.66 over
# 50 episodes, docs/zoo/robomimic_lift_850steps_eval.json): success rises steeply with training length (400 steps:
# 0/50, 700: 0.14, 1000: 0.78, 3000: 50/50, which leaves fine-tuning nothing to do).
dataset:
  repo_id: local/robomimic_lift
  root: outputs/demos/robomimic_lift
model:
  type: diffusion
  n_obs_steps: 2
  horizon: 8
  n_action_steps: 4
  down_dims: [32, 64]
  diffusion_step_embed_dim: 32
  num_train_timesteps: 20
  num_inference_steps: 8
output_dir: outputs/bases/robomimic_lift
steps: 850
batch_size: 128
lr: 0.001
warmup_steps: 100
seed: 0
log_every: 100
