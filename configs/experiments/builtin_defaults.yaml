# lerobot-dfx sweep --experiment=configs/experiments/builtin_defaults.yaml --jobs=2
# lerobot-dfx report --runs=outputs/sweeps/builtin_defaults --out=docs/results/builtin_defaults --copy_runs=true
# Issue 13: the main job itself (DSRL-NA + DF-ExpEnse, configs/builtin/finetune.yaml, 24k env steps, evaluation
# every 4k over 100 episodes in both policy modes), with its former defaults (`paper_target`: the paper's soft TD
# target, temperature from 0.001, min over all K = 10 heads, 2 distillation steps per round) against the Lift
# CPU recipe's learner changes (`lift_recipe`: no entropy bonus in the TD target, temperature from 0.01, a random
# pair of target heads, 1 distillation step per round; lr and tau stay the CPU defaults), on the same seeds.
name: builtin_defaults
output_dir: outputs/sweeps/builtin_defaults
tasks:
  two_route:
    base.path: outputs/bases/two_route
presets:
  - dfexpense
variants:
  paper_target:
    algorithm: {backup_entropy: true, init_temperature: 0.001, target_heads: 0, noise_critic_steps: 2}
  lift_recipe:
    algorithm: {backup_entropy: false, init_temperature: 0.01, target_heads: 2, noise_critic_steps: 1}
seeds: [0, 1, 2]
common:
  total_env_steps: 24000
  eval_every: 4000
  eval_episodes: 100
