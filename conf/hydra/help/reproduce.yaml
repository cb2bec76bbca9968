# @package hydra.help
# `python -m stages.reproduce --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.reproduce
header: |
  ${hydra.help.app_name}: runs simulate, lift, identify, design and evaluate in order; each is skipped when up to date.
  It reads and writes everything under artifacts_dir (default artifacts/<experiment>).
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). docs/stages/, says more.

  Example:
    python -m stages.reproduce experiment=paper artifacts_dir=/tmp/kq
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
