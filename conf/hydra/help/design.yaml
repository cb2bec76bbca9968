# @package hydra.help
# `python -m stages.design --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.design
header: |
  ${hydra.help.app_name}: designs the LQR in the lifted space, with controllability checks and the spectrum.
  It reads identify/model.npz; writes design/lqr.npz, design/modes.md, design/figures/spectrum.{png,pdf}.
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). docs/stages/, says more.

  Example:
    python -m stages.design design.uncontrollable=exclude artifacts_dir=/tmp/kq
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
