# lerobot-dfx finetune --config_path=configs/resfit/two_arm_transport.yaml --base.path=<your base> --demos.root=<its demos>
# ResFiT + DF-ExpEnse on robosuite's two_arm_transport (the stand-in for the paper's DexMimicGen bimanual tasks), with the
# ResFiT reference's hyperparameters (action scale 0.2 for bimanual, critic lr 1e-4, actor lr within 1e-6..5e-6,
# UTD 4, n-step 3, gamma 0.99, K 10, 50/50 demo mixing, 10k critic warm-up). GPU-sized budget.
base:
  path: outputs/bases/two_arm_transport
task: two_arm_transport
exploration:
  type: dfexpense
n_envs: 4
num_inference_steps: 8
total_env_steps: 300000  # our budget choice
eval_every: 25000
eval_episodes: 100
demos:
  repo_id: local/two_arm_transport
  root: outputs/demos/two_arm_transport
algorithm:
  type: resfit
  hidden: 1024  # our choice (a GPU-sized MLP)
  layers: 3
  activation: relu
  ensemble_size: 10
  action_scale: 0.2
  exploration_std: 0.05
  target_noise_std: 0.05
  target_noise_clip: 0.3
  n_step: 3
  gamma: 0.99
  critic_lr: 0.0001
  actor_lr: 0.000003
  weight_decay: 0.0001
  grad_clip: 1.0
  tau: 0.005
  batch_size: 256
  gradient_steps: 4
  critic_warmup_steps: 10000  # counted in gradient steps here
  actor_delay: 2
  offline_fraction: 0.5
