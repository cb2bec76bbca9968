# @package hydra.help
# `python -m stages.ingest --help` (selected by stages/_runner.py when --help is given).
app_name: python -m stages.ingest
header: |
  ${hydra.help.app_name}: flights recorded elsewhere (ROS 2 bag, PX4 ULog, CSV) as simulate/trajectories.npz.
  It reads the files of ingest.files (training) and ingest.test_files (held out); lift, identify,
  design and evaluate then run on them unchanged. simulate will not overwrite them without force=true.
  docs/ingest.md says which topics and conventions each source takes.

  Example:
    python -m stages.ingest ingest=ros2 ingest.files=[data/samples/ros2/train.mcap] ingest.test_files=[data/samples/ros2/test.mcap] artifacts_dir=/tmp/kq
footer: |
  Print the resolved config: ${hydra.help.app_name} ingest=ros2 --cfg job --resolve
  Hydra's own options: ${hydra.help.app_name} --hydra-help
template: |
  ${hydra.help.header}
  == Config groups (group=option) ==
  $APP_CONFIG_GROUPS

  == Config (override any key: key=value) ==
  $CONFIG
  ${hydra.help.footer}
