# lerobot-dfx finetune --config_path=configs/dsrl/lift_cpu.yaml
# DSRL-NA + DF-ExpEnse on RoboMimic Lift with the zoo's Lift base (docs/zoo.md: 850 pretraining steps), sized for
# a 2-core CPU: the results and the command are in docs/results/lift_learner/.
# The learner: distillation pairs stored per replay row (made in the collection's base call: no base call in the
# distillation) and the paper's exact TD target through Q^A o base, with three measured departures for this
# budget (docs/results/lift_learner/README.md): no entropy bonus in the TD target (with it, and episodes ending at
# success, not succeeding is worth more than succeeding: every run lost the base), a random pair of target heads
# (the min over all 10 drifts to Q ~ -2 with gamma 0.99 and swings 0.28-0.94), lr 3e-4 and temperature 0.01.
base:
  path: outputs/bases/robomimic_lift
task: robomimic_lift
exploration:
  type: dfexpense
n_envs: 4
num_inference_steps: 8  # the base's own DDIM steps: step 0 acts like the base
total_env_steps: 30000
learning_starts: 1000
eval_every: 5000
eval_episodes: 50  # +-0.09-0.13 per point (95%); the kept policies get 100 held-out episodes each
final_eval_episodes: 100
eval_n_envs: 10
eval_modes: [stochastic]  # the reference's metric; the deterministic mode doubles the evaluation time
checkpoint_every: 10000
seed: 0
torch_threads: 1
algorithm:
  type: dsrl
  hidden: 128
  layers: 3
  ensemble_size: 10
  lr: 0.0003  # the reference's
  batch_size: 128
  gamma: 0.99  # Lift episodes last up to 75 decisions (300 steps, chunks of 4)
  tau: 0.05
  action_magnitude: 1.5
  init_temperature: 0.01
  backup_entropy: false  # the entropy stays in the actor's loss only
  target_heads: 2  # REDQ's random pair in the TD min
  gradient_steps: 2
  noise_critic_steps: 2
  distill_source: stored
  pairs_per_row: 4
  td_bootstrap: action_critic
