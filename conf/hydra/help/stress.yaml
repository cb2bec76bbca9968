# @package hydra.help
# `python -m stages.stress --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.stress
header: |
  ${hydra.help.app_name}: runs the controllers where the motor limits bind (very fast flights,
  large-offset hover recovery) and on a heavier, slower-turning true vehicle.
  It reads simulate/trajectories.npz, identify/model.npz and design/lqr.npz; writes stress/.
  Run it after the five stages (make reproduce, or python -m stages.reproduce).
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). README.md, "Stages", says more.

  Example:
    python -m stages.stress experiment=improved artifacts_dir=artifacts/improved
footer: |
  Print the resolved config: ${hydra.help.app_name} --cfg job --resolve
  Hydra's own options: ${hydra.help.app_name} --hydra-help
template: |
  ${hydra.help.header}
  == Config groups (group=option) ==
  $APP_CONFIG_GROUPS

  == Config (override any key: key=value) ==
  $CONFIG
  ${hydra.help.footer}
