# lerobot-dfx sweep --experiment=configs/experiments/lift_resfit_scale.yaml --jobs=1 --order=seeds
# Does the residual's bound limit ResFiT on Lift? On lift_resfit's runs half the residual's entries sit at >= 95% of
# its 0.1 bound on the final policies' own episodes (docs/results/lift_resfit/). These are lift_resfit's vanilla runs
# with twice the room (action_scale 0.2, the reference's bimanual value), everything else the same (base, demos,
# seeds, evaluation episodes), so each pairs seed by seed with lift_resfit's vanilla run. ~35 min a run here.
name: lift_resfit_scale
output_dir: outputs/sweeps/lift_resfit_scale
tasks:
  robomimic_lift:
    config_path: configs/resfit/lift_cpu.yaml
    final_eval_episodes: 0
    eval_episodes: 100
presets: [vanilla]
variants:
  scale02:
    algorithm: {action_scale: 0.2}
seeds: [0, 1, 2]
