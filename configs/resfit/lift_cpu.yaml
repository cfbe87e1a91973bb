# lerobot-dfx finetune --config_path=configs/resfit/lift_cpu.yaml
# ResFiT + DF-ExpEnse on RoboMimic Lift, CPU-sized (2 cores), on the pinned Lift base (docs/results/lift_compare/)
# with its own 100 scripted-expert demos mixed 50/50 into every batch as the reference does (make them with
# `lerobot-dfx demos --config_path=configs/zoo/demos_robomimic_lift.yaml`). The reference's per-env-step values in
# our per-decision units, chunks of c = 4 env steps, N = 4 agents (docs/resfit_units.md): gamma 0.99^4, n-step 3
# steps -> 1 decision, one actor update per 4 critic updates, warm-up 10k env steps -> 2,500 rows, replay 200k ->
# 50k rows; the reference's reuse of each stored row (4 updates per transition: 16 per fleet round of 4 rows) rather
# than its 4 updates per env step (64 per round), which 2 cores cannot afford: the residual then moves ~4x slower per
# env step than the reference's. Widths and learning rates are the CPU ones of configs/resfit/builtin.yaml (the
# reference's actor lr 1e-6..5e-6 is tuned for ~1M-step runs). The base chunks are stored per replay row (one
# w ~ N(0, I) each for s and s', as the reference stores the base's action with the observation): drawing them in
# every update (base_chunks: fresh) sends 512 rows through the base 16 times a round, ~12x the learner's time here
# (scripts/bench_resfit_learner.py, docs/benchmarks.md), ~3 h of a run on 2 cores.
base:
  path: docs/results/lift_compare/base
task: robomimic_lift
exploration:
  type: dfexpense
n_envs: 4
num_inference_steps: 8
total_env_steps: 30000
learning_starts: 2500  # rows: the reference's 10k warm-up env steps / c
buffer_capacity: 50000  # rows: the reference's 200k transitions / c
eval_every: 5000
eval_episodes: 50  # +-0.09-0.13 per point (95%); the kept policies get 100 held-out episodes each
final_eval_episodes: 100
eval_n_envs: 10
eval_modes: [deterministic]  # the ResFiT reference evaluates the residual without its exploration noise: step 0 is the base itself
checkpoint_every: 10000
seed: 0
torch_threads: 1
demos:
  repo_id: local/robomimic_lift
  root: outputs/demos/robomimic_lift
algorithm:
  type: resfit
  hidden: 128
  layers: 3
  activation: relu
  ensemble_size: 10
  action_scale: 0.1  # the reference's single-arm scale
  exploration_std: 0.05
  target_noise_std: 0.05
  target_noise_clip: 0.3
  n_step: 1  # decisions: the reference's 3 env steps, rounded up to one chunk of 4
  gamma: 0.9606  # per decision: 0.99 per env step, ^4
  critic_lr: 0.001
  actor_lr: 0.0001
  weight_decay: 0.0001
  grad_clip: 1.0
  tau: 0.05
  batch_size: 256
  gradient_steps: 16  # per fleet round: the reference's 4 updates per stored transition x 4 rows
  critic_warmup_steps: 300
  actor_delay: 4  # the reference: one actor update per 4 critic updates
  offline_fraction: 0.5
  base_chunks: stored
  refresh_rows: 8  # a_base(s') made per collection base call: twice the rows a decision of the 4 agents adds
