# @package hydra.help
# `python -m stages.lift --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.lift
header: |
  ${hydra.help.app_name}: lifts every snapshot of every flight with the configured observables.
  It reads simulate/trajectories.npz; writes lift/lifted.npz.
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). docs/stages/, says more.

  Example:
    python -m stages.lift lift=dedup artifacts_dir=/tmp/kq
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
