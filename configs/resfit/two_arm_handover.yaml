# lerobot-dfx finetune --config_path=configs/resfit/two_arm_handover.yaml --base.path=<your base> --demos.root=<its demos>
# ResFiT + DF-ExpEnse on robosuite's two_arm_handover (the stand-in for the paper's DexMimicGen bimanual tasks), with the
# ResFiT reference's hyperparameters (action scale 0.2 for bimanual, critic lr 1e-4, actor lr within 1e-6..5e-6,
# K 10, 50/50 demo mixing, 10k critic warm-up), its per-env-step UTD 4, n-step 3, gamma 0.99, warm-up 10k and replay
# 200k converted to our per-decision units for a base with chunks of c = 4 env steps and a fleet of N = 4
# (docs/resfit_units.md): gamma 0.99^4, n-step 1 decision, 4 x 4 x 4 = 64 updates per fleet round, warm-up
# 10k / 4 rows, replay 200k / 4 rows. Another chunk length: redo the arithmetic there. GPU-sized budget.
base:
  path: outputs/bases/two_arm_handover
task: two_arm_handover
exploration:
  type: dfexpense
n_envs: 4
num_inference_steps: 8
total_env_steps: 300000  # our budget choice
learning_starts: 2500  # rows: the reference's 10k env steps / c
buffer_capacity: 50000  # rows: the reference's 200k transitions / c
eval_every: 25000
eval_episodes: 100
demos:
  repo_id: local/two_arm_handover
  root: outputs/demos/two_arm_handover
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
  n_step: 1  # decisions: the reference's 3 env steps, rounded up to one chunk of 4
  gamma: 0.9606  # per decision: 0.99 per env step, ^4
  critic_lr: 0.0001
  actor_lr: 0.000003
  weight_decay: 0.0001
  grad_clip: 1.0
  tau: 0.005
  batch_size: 256
  gradient_steps: 64  # per fleet round: 4 per env step x 4 env steps x 4 agents
  critic_warmup_steps: 10000  # counted in gradient steps here
  actor_delay: 4  # the reference: one actor update per 4 critic updates
  offline_fraction: 0.5
