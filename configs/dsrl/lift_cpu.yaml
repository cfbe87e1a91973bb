# lerobot-dfx finetune --config_path=configs/dsrl/lift_cpu.yaml
# DSRL-NA + DF-ExpEnse on RoboMimic Lift with the zoo's Lift base (docs/zoo.md: 850 pretraining steps, ~0.4-0.66
# success), sized for a 2-core CPU: the results and the command are in docs/results/lift_learner/.
# The learner: distillation pairs stored per replay row (made in the collection's base call: no base call in the
# distillation) and the paper's exact TD target through Q^A o base. The approximation td_bootstrap: noise_critic
# (no base call at all) collapsed here (docs/results/lift_learner/).
base:
  path: outputs/bases/robomimic_lift
task: robomimic_lift
exploration:
  type: dfexpense
n_envs: 4
num_inference_steps: 8  # the base's own DDIM steps: step 0 acts like the base
total_env_steps: 40000
learning_starts: 1000
eval_every: 10000
eval_episodes: 100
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
  lr: 0.001
  batch_size: 128
  gamma: 0.99  # Lift episodes last up to 75 decisions (300 steps, chunks of 4)
  tau: 0.05
  action_magnitude: 1.5
  init_temperature: 0.001
  gradient_steps: 2
  noise_critic_steps: 2
  distill_source: stored
  pairs_per_row: 4
  td_bootstrap: action_critic
