# @package _global_
# What every study's jobs share: the setup the studies were designed on (docs/sweeps.md#studies):
# PD-tracked helices at heading zero, trained with the `excited` motor dither, the world-frame
# `dedup` lift (29 coordinates), the paper's LQR weights, 20 held-out helices per seed; a lighter
# evaluate (NRMSE in full, the Koopman-LQR alone in closed loop, fewer hover trials) and no figures
# or MCAP recordings per job (the study's own figures come from `python -m stages.summary`).
defaults:
  - override /simulate: excited
  - override /lift: dedup
  - override /design: paper
  - override /controller: [koopman_lqr]
simulate:
  train: {families: [helix], yaw_modes: [zero], n_per_case: 20, counts: {}}   # 20 training helices
  test: {families: [helix], yaw_modes: [zero], n_per_case: 20, counts: {}}    # held-out flights per seed (own seed stream: same for every job of a seed)
  mcap: false              # recordings nobody opens; writing them is most of simulate's time
identify:                  # one linear model, as the paper (not improved's bilinear predictor beside a state-only controller model)
  bilinear: []
  input_quadratic: false
  predictor_observables: null
  control_observables: null
  relift_steps: null       # lift once, as the paper
design:
  uncontrollable: exclude  # score every fit, also one whose marginal modes the inputs do not reach
evaluate:
  horizons: [150, 200]     # 1.5 s (paper's Table II) and 200 steps (its figure)
  windows_per_flight: 3    # per horizon: 60 windows over the 20 held-out flights
  max_horizon: 200
  closed_loop_duration: 10.0
  score_after: 0.0         # tracking RMS over the whole 10 s
  hover_recovery: {n_trials: 20, duration: 10.0, random_heading: false}
  figures: false
  mcap: false
