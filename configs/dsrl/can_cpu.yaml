# lerobot-dfx finetune --config_path=configs/dsrl/can_cpu.yaml
# DSRL-NA + DF-ExpEnse on RoboMimic Can, sized for a 2-core CPU: the Lift CPU config's learner (stored
# distillation pairs, the exact TD target, no entropy bonus in it, a random pair of target heads, lr 3e-4,
# temperature 0.01; configs/dsrl/lift_cpu.yaml says why) on the pinned zoo Can base (docs/results/can_compare/:
# 0.24 over 100 episodes). The budget (30k env steps, as Lift's) is a first try, not yet shown to let any method
# rise on Can: configs/experiments/can_compare.yaml. Not run yet.
base:
  path: docs/results/can_compare/base
task: robomimic_can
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
  gamma: 0.99  # Can episodes last up to 75 decisions (300 steps, chunks of 4)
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
