# PX4 ULog: NED world, FRD body, scalar-first quaternions, microseconds, normalised motor commands.
defaults:
  - common
  - _self_
source: ulog
conventions:
  world: ned
  body: frd
  time_scale: 1.0e-6
input:
  kind: normalized
