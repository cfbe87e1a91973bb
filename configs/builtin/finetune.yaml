# lerobot-dfx finetune --config_path=configs/builtin/finetune.yaml
# The main job's defaults, written out: DSRL-NA + DF-ExpEnse on the built-in task, CPU-sized (2 cores).
base:
  path: outputs/bases/two_route
task: two_route
exploration:
  type: dfexpense
n_envs: 4
fleet_in_step: true  # an agent whose episode ended mid-chunk waits: the fleet decides together
total_env_steps: 24000
learning_starts: 256
eval_every: 4000
eval_episodes: 100
eval_n_envs: 0  # one env per episode (100): the episodes share every base call
num_inference_steps: 4
seed: 0
torch_threads: 1
learner_threads: 1  # 0: two threads on a 2-core machine for the updates (1.5x faster rounds, another curve)
algorithm:
  type: dsrl
  hidden: 128
  layers: 3
  activation: tanh
  ensemble_size: 10
  lr: 0.001
  batch_size: 128
  gamma: 0.97
  tau: 0.05
  action_magnitude: 1.5
  target_entropy: 0.0
  init_temperature: 0.01
  noise_critic_steps: 1
  gradient_steps: 1
  target_heads: 2
  backup_entropy: false
  distill_source: stored  # Q^W distilled on N(0, I) pairs made in the collection's base call: one learner for every method
  pairs_per_row: 4
  td_bootstrap: refreshed  # a' kept per replay row, refresh_rows remade in each collection base call
  refresh_rows: 22  # per base call: one per fleet decision in step (docs/results/builtin_in_step/)
