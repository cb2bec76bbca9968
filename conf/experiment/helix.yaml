# @package _global_
# Helices only, predicted as well as we can: the paper's claim (Table II) tested on 20 held-out
# helices at every heading mode, with improved's prediction model (bilinear, re-lifted every step)
# and its separate linear control model, both fitted on 10 helices only. docs/experiments.md says what
# it gives and what it does not.
defaults:
  - override /simulate: excited
  - override /lift: heading_attitude
  - override /identify: ls
  - override /design: improved
  - override /controller: [koopman_lqr, pid]   # the PID baseline in every experiment; local_lqr is flown in experiment=improved
experiment: helix
identify:
  # As experiment=improved (docs/stages/identify.md).
  bilinear: ["R[0,0]", "R[1,0]", "R[2,0]", "R[0,1]", "R[1,1]", "R[2,1]", "R[0,2]", "R[1,2]", "R[2,2]",
             omega_x, omega_y, omega_z, "R_omega[0,2]", "R_omega[1,2]", "R_omega[2,2]",
             "R_omega2[0,2]", "R_omega2[1,2]", "R_omega2[2,2]"]
  input_quadratic: true
  # The controllers' model: the state alone in the heading frame (14 coordinates), linear, fitted
  # on the same snapshots. Measured against the lift=heading coordinates (29) on improved's 80
  # held-out flights: 0 / 80 diverged with both, hover recovery 100 / 100 against 98 / 100, and
  # lower tracking RMS on every family (fast helices 60-400x); on helix's ten training helices the
  # 29-coordinate model recovers hover 1 / 100. The predictor's coordinates cannot be controlled at
  # all (input-free marginal modes, mostly q_w). docs/stages/identify.md.
  control_observables: [{name: const}, {name: x}]
  relift_steps: 1        # steps: re-lift the predicted state every step
simulate:
  train:
    families: [helix]
    yaw_modes: [zero, constant]
    n_per_case: 5        # 10 training flights
  test:
    families: [helix]
    yaw_modes: [zero, constant, tangent, sweep]
    n_per_case: 5        # 20 held-out helices
evaluate:
  figure_flight: test/helix/sweep/0   # the figures show a flight of their own (paper: the first helix)
