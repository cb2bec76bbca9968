# The paper's data protocol: five PD-tracked helices, 30 s at dt = 0.01 s, no input excitation.
family: helix
n_trajectories: 5        # training flights
n_test_trajectories: 3   # held-out flights, drawn from a separate seed stream
duration: 30.0           # s
dt: 0.01                 # s
yaw_mode: zero           # zero | tangent (paper does not say)
helix:
  radius: [1.0, 5.0]        # m, uniform
  height: [1.0, 6.0]        # m climbed over the flight, uniform
  angular_rate: [0.3, 0.8]  # rad/s, uniform (paper does not say)
pd:
  position_omega_n: 2.0   # rad/s
  position_zeta: 1.0
  attitude_omega_n: 25.0  # rad/s
  attitude_zeta: 0.9
excitation:
  amplitude: 0.0          # N per motor; 0 = off (paper protocol)
  hold_steps: 1
  distribution: uniform   # uniform | gaussian
mcap: true               # write trajectories.mcap (Foxglove); the studies' sweeps switch it off
measurement_noise:       # Gaussian noise on the recorded states of the training flights (pipeline.noise)
  level: 0.0              # multiplier of every std below; 0 = off (paper protocol)
  std:                    # per component at level 1; attitude as a body rotation vector
    position: 0.005       # m
    velocity: 0.01        # m/s
    attitude: 0.005       # rad
    angular_velocity: 0.01  # rad/s
