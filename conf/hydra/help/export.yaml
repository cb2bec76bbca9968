# @package hydra.help
# `python -m stages.export --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.export
header: |
  ${hydra.help.app_name}: the flights of simulate/trajectories.npz as ROS 2 bags (export/train.mcap, export/test.mcap).
  nav_msgs/Odometry on /odom, motor thrusts (N) on /thrusts, the vehicle in the bag's metadata;
  python -m stages.ingest ingest=ros2 brings them back in (docs/ingest.md).

  Example:
    python -m stages.export artifacts_dir=/tmp/kq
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
