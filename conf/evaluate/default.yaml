horizons: [150, 200]   # open-loop prediction windows: 1.5 s (paper's text) and 200 steps (its figure)
n_windows: 100         # windows per horizon, seeded random starts
split: test            # which flights the NRMSE compares: test (held out) | train
max_horizon: 500       # NRMSE-vs-horizon curve, 1..max_horizon steps
closed_loop_duration: 30.0   # s of each held-out helix flown in closed loop
score_after: 5.0       # s; tracking RMS leaves out the start transient before this time
closed_loop_offset:    # random initial error of each held-out helix flight (uniform direction, magnitude U(0, bound))
  position: 0.5        # m
  velocity: 0.0        # m/s
  attitude_deg: 10.0   # deg, rotation about a random axis
  angular_velocity: 0.5  # rad/s
hover_recovery:        # stabilise hover at the origin from random offsets
  n_trials: 100
  duration: 10.0       # s (yaw, the least actuated axis, needs the time)
  offset: {position: 1.0, velocity: 0.0, attitude_deg: 30.0, angular_velocity: 2.0}
  success_position: 0.05     # m, final position error for a success
  success_attitude_deg: 2.0  # deg, final attitude error for a success
