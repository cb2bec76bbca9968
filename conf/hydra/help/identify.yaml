# @package hydra.help
# `python -m stages.identify --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.identify
header: |
  ${hydra.help.app_name}: fits the lifted linear model z+ = A z + B u, x = C z (torch).
  It reads lift/lifted.npz; writes identify/model.npz. The method is a group: identify=ls|tls|l1|dmdc.
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). docs/stages/, says more.

  Example:
    python -m stages.identify identify=l1 identify.l1.alpha=1e-3 artifacts_dir=/tmp/kq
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
