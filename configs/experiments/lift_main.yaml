# lerobot-dfx sweep --experiment=configs/experiments/lift_main.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/lift --out=docs/results/lift     (with lift_ablations.yaml)
# The main comparison on RoboMimic Lift (robosuite), CPU-sized: DSRL-NA with the built-in networks, a
# 2000-env-step budget, 10 eval episodes per point. The base is the zoo's under-trained Lift base
# (configs/zoo/pretrain_robomimic_lift.yaml with steps=850; 0.66 over 50 episodes with N(0, I) noise and 8 DDIM
# steps). The paper-sized config is configs/dsrl/lift.yaml (a GPU machine: 100k env steps, width 2048).
name: lift_main
output_dir: outputs/sweeps/lift/main
tasks:
  robomimic_lift:
    base.path: outputs/bases/robomimic_lift_850steps
presets: [dfexpense, vanilla, maxq, e3b_state, plan2explore]
seeds: [0, 1, 2]
common:
  total_env_steps: 2000
  eval_every: 1000
  eval_episodes: 10
  eval_n_envs: 5
  learning_starts: 64
  algorithm:
    batch_size: 64
    noise_critic_steps: 1
