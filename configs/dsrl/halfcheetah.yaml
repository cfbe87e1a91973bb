# lerobot-dfx finetune --config_path=configs/dsrl/halfcheetah.yaml --base.path=<your pretrained base>
# The paper's DSRL-NA + DF-ExpEnse hyperparameters for halfcheetah (Tables in its appendix). GPU-sized: on a 2-core CPU
# use the built-in config (configs/builtin/finetune.yaml) instead.
base:
  path: outputs/bases/halfcheetah
task: halfcheetah
exploration:
  type: dfexpense
n_envs: 4
num_inference_steps: 5
total_env_steps: 1000000  # our budget choice, not a value from the paper
eval_every: 20000
eval_episodes: 100
algorithm:
  type: dsrl
  hidden: 1024
  layers: 3
  activation: tanh
  ensemble_size: 10
  lr: 0.0003
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  action_magnitude: 1.5
  target_entropy: 0.0
  init_temperature: 1.0  # the reference's start (the CPU default 0.01 is for the built-in budget)
  noise_critic_steps: 10
  backup_entropy: true  # the paper's soft TD target (SAC's)
  target_heads: 0  # min over all K target heads, as the reference
  update_path: round  # the reference's schedule: the distillation steps once per training call
  distill_source: base  # fresh w ~ N(0, I) through the base at every distillation step, as the reference
  td_bootstrap: action_critic  # a' = pi_dp(s', w'), w' ~ pi_theta(s') through the base in every update, as the reference
  gradient_steps: 20
