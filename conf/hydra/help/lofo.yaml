# @package hydra.help
# `python -m stages.lofo --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.lofo
header: |
  ${hydra.help.app_name}: leave one family out: trains on every training family but one and scores on the
  one left out. It reads simulate/trajectories.npz; writes lofo/lofo.{csv,md}.
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). README.md, "Stages", says more.

  Example:
    python -m stages.lofo experiment=improved artifacts_dir=artifacts/improved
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
