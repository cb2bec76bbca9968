horizons: [150, 200]   # open-loop prediction windows: 1.5 s (paper's text) and 200 steps (its figure)
n_windows: 100         # windows per horizon, seeded random starts
split: test            # which flights the NRMSE compares: test (held out) | train
max_horizon: 500       # NRMSE-vs-horizon curve, 1..max_horizon steps
closed_loop_duration: 30.0   # s of each held-out helix flown in closed loop
controllers: [koopman_lqr, pid, local_lqr]
