horizons: [150, 500]   # open-loop prediction windows: 1.5 s (paper's Table II) and 5 s
windows_per_flight: 4  # prediction windows per held-out flight and horizon, seeded random starts
split: test            # which flights are scored: test (held out) | train
max_horizon: 500       # NRMSE-vs-horizon curve, 1..max_horizon steps (one window per flight)
n_bootstrap: 2000      # bootstrap resamples (flights resampled, not windows) for the 95 % CIs
confidence: 0.95       # coverage of the confidence intervals on the means
small_signal:          # true-signal RMS below which a row's NRMSE is flagged "inflated" (small denominator)
  position: 0.5        # m
  velocity: 0.5        # m/s
  euler: 0.2           # rad (zero heading: only the tilt, ~0.1 rad, is in the denominator)
  angular_velocity: 0.2  # rad/s (the helices turn at ~0.1 rad/s)
mcap_flights: 4        # held-out flights written to closed_loop.mcap (the first of each family, then more)
closed_loop_duration: 30.0   # s of each held-out flight flown in closed loop
score_after: 5.0       # s; closed-loop tracking RMS leaves out the start transient before this time
closed_loop_offset:    # random initial error of each held-out flight (uniform direction, magnitude U(0, bound))
  position: 0.5        # m
  velocity: 0.0        # m/s
  attitude_deg: 10.0   # deg, rotation about a random axis
  angular_velocity: 0.5  # rad/s
hover_recovery:        # stabilise hover at the origin from random offsets
  n_trials: 100
  duration: 10.0       # s (yaw, the least actuated axis, needs the time)
  random_heading: true # hover heading of each trial ~ U[-pi, pi) (false: heading 0)
  offset: {position: 1.0, velocity: 0.0, attitude_deg: 30.0, angular_velocity: 2.0}
  success_position: 0.05     # m, final position error for a success
  success_attitude_deg: 2.0  # deg, final attitude error for a success
figure_flight: null    # held-out flight the state-grid figures show (a label, e.g. test/helix/zero/0); null = the first
figures: true          # draw evaluate/figures/*; the studies' sweeps switch them off
mcap: true             # write prediction.mcap and closed_loop.mcap; the studies' sweeps switch them off
world_scenarios:       # hover in a non-ideal world (pipeline/world_scenarios.py; skipped in world=ideal)
  n_trials: 20         # per controller and condition, random heading; same trials, wind and noise for every controller
  duration: 10.0       # s
  score_after: 5.0     # s left out of the wind levels' position RMS
  steady_window: 2.0   # s: steady offset = |mean position error| over the last this many seconds
  wind_forces: [0.0, 0.5, 1.0, 1.5]   # N, mean wind as its drag force at hover (speed = force / world.drag[0])
  event_time: 2.0      # s, when the payload is added and when the motor fails
  payload_scale: 1.3   # mass and inertia after the payload step / nominal
  fault_motor: 0
  fault_efficiency: 0.8  # the failed motor's share of its thrust
  tolerance: 0.02      # m: recovered = within this of the hover point ...
  recovery_time: 3.0   # s ... within this long after the event, and staying there
mcap_period: 0.03      # s between states recorded in closed_loop.mcap and prediction.mcap (nearest whole number of steps); windows.npz has every step
