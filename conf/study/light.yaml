# @package _global_
# What every study's jobs share: 20 held-out flights per seed, a lighter evaluate (NRMSE in full,
# the Koopman-LQR alone in closed loop, fewer hover trials) and no figures or MCAP recordings per
# job (the study's own figures come from `python -m stages.summary`).
simulate:
  n_test_trajectories: 20  # held-out flights per seed (a separate seed stream: same for every job of a seed)
  mcap: false              # recordings nobody opens; writing them is most of simulate's time
design:
  uncontrollable: exclude  # score every fit, also one whose marginal modes the inputs do not reach
evaluate:
  n_windows: 50            # per horizon, over the 20 held-out flights
  max_horizon: 200
  controllers: [koopman_lqr]
  closed_loop_duration: 10.0
  hover_recovery: {n_trials: 20, duration: 10.0}
  figures: false
  mcap: false
