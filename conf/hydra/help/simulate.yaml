# @package hydra.help
# `python -m stages.simulate --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.simulate
header: |
  ${hydra.help.app_name}: PD-tracked flights of the 6-DOF quadrotor (training and held-out).
  It writes simulate/trajectories.npz (states, thrusts, references) and simulate/trajectories.mcap (Foxglove).
  world=realistic flies them in wind, drag, motor lag, latency and sensor noise (docs/world.md).
  Every path is under artifacts_dir; a stage whose inputs, config and code are unchanged
  prints "up to date" (force=true reruns it). README.md, "Stages", says more.

  Example:
    python -m stages.simulate simulate.train.n_per_case=8 seed=3 artifacts_dir=/tmp/kq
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
