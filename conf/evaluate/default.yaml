horizons: [150, 200]   # open-loop prediction windows: 1.5 s (paper's text) and 200 steps (its figure)
n_windows: 100         # windows per horizon, seeded random starts
split: test            # which flights the NRMSE compares: test (held out) | train
max_horizon: 500       # NRMSE-vs-horizon curve, 1..max_horizon steps
closed_loop_duration: 30.0   # s of each held-out helix flown in closed loop
controllers: [koopman_lqr, pid, local_lqr]
pid:                   # cascaded PID baseline (pipeline.controllers.CascadedPID)
  position_kp: 4.0     # 1/s^2
  position_ki: 0.5     # 1/s^3
  position_kd: 4.0     # 1/s
  attitude_kp: 400.0   # 1/s^2 (per unit inertia)
  attitude_ki: 20.0    # 1/s^3
  attitude_kd: 36.0    # 1/s
  position_integral_limit: 2.0   # m s
  attitude_integral_limit: 0.2   # rad s
  max_tilt: 0.7        # rad
