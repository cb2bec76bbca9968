# ROS 2 bags in MCAP (REP 103: ENU world, FLU body; Odometry's twist in the body frame).
defaults:
  - common
  - _self_
source: ros2
conventions:
  velocity_frame: body
