# lerobot-dfx finetune --config_path=configs/resfit/builtin.yaml
# ResFiT + DF-ExpEnse on the built-in task, CPU-sized (2 cores): the ResFiTConfig defaults, spelled out.
base:
  path: outputs/bases/two_route
task: two_route
exploration:
  type: dfexpense
n_envs: 4
total_env_steps: 24000
eval_every: 4000
eval_episodes: 100
num_inference_steps: 4
demos:
  repo_id: local/two_route
  root: outputs/demos/two_route
algorithm:
  type: resfit
  hidden: 128
  layers: 3
  activation: relu
  ensemble_size: 10
  action_scale: 0.1
  exploration_std: 0.05
  target_noise_std: 0.05
  target_noise_clip: 0.3
  n_step: 3
  gamma: 0.97
  critic_lr: 0.001
  actor_lr: 0.0001
  weight_decay: 0.0001
  grad_clip: 1.0
  tau: 0.05
  batch_size: 128
  gradient_steps: 1
  critic_warmup_steps: 300
  actor_delay: 2
  offline_fraction: 0.5
