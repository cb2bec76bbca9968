# The bags `python -m stages.rotorpy rotorpy=hummingbird` writes: rotor speeds in rad/s of rotorpy's
# Hummingbird (rotors 1-4 at (+-0.1202, +-0.1202) m, rotorpy's 0.17 m arm at 45 deg, directions 1, -1, 1, -1), nav_msgs/Odometry.
defaults:
  - ros2
  - _self_
ros2:
  input: /rotor_speeds   # the rotors' speeds at each step (applied); /rotor_speeds_cmd: what the controller commanded
input:
  kind: rotor_speed
  thrust_coefficient: 5.57e-6   # N/(rad/s)^2, Hummingbird k_eta
  mixer: [[1.0, 1.0, 1.0, 1.0],
          [0.12020815280060002, -0.12020815280060002, -0.12020815280060002, 0.12020815280060002],
          [-0.12020815280060002, -0.12020815280060002, 0.12020815280060002, 0.12020815280060002],
          [0.024416517055655295, -0.024416517055655295, 0.024416517055655295, -0.024416517055655295]]
