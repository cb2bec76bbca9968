# @package hydra.help
# `python -m stages.evaluate --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.evaluate
header: |
  ${hydra.help.app_name}: scores the model: open-loop NRMSE (Table II), NRMSE against horizon, closed loop, hover recovery.
  It reads every upstream artifact; writes evaluate/ (tables, figures, MCAPs) and report.md.
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). docs/stages/, says more.

  Example:
    python -m stages.evaluate evaluate.windows_per_flight=8 artifacts_dir=/tmp/kq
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
