# @package _global_
# Our default; docs/experiments.md says what changed against the paper and why.
defaults:
  - override /simulate: envelope
  - override /lift: heading_attitude
  - override /identify: ls
  - override /design: improved
experiment: improved
identify:
  # Two models fitted on the one lifted data set (docs/stages/identify.md).
  # The prediction model: every lifted coordinate (lift=heading_attitude, 57), with the products
  # of R, omega and the thrust axis's rates R hat(omega) e3, R hat(omega)^2 e3 with each motor
  # thrust about hover (18 x 4 extra input columns).
  bilinear: ["R[0,0]", "R[1,0]", "R[2,0]", "R[0,1]", "R[1,1]", "R[2,1]", "R[0,2]", "R[1,2]", "R[2,2]",
             omega_x, omega_y, omega_z, "R_omega[0,2]", "R_omega[1,2]", "R_omega[2,2]",
             "R_omega2[0,2]", "R_omega2[1,2]", "R_omega2[2,2]"]
  # And the products of the motor thrusts about hover with each other (10 more input columns): the
  # rigid body's one-step rate update is quadratic in the thrusts held over a step (dt^3 term of
  # J^-1 (alpha x J alpha), alpha = J^-1 tau(u)); without them least squares pushes that term into
  # the state coefficients and a left-out family (fast helices) is predicted 5x worse than in
  # distribution (docs/stages/evaluate.md#leave-one-family-out).
  input_quadratic: true
  # The controllers' model: the state alone in the heading frame (14 coordinates), linear, fitted
  # on the same snapshots. Measured against the lift=heading coordinates (29) on improved's 80
  # held-out flights: 0 / 80 diverged with both, hover recovery 100 / 100 against 98 / 100, and
  # lower tracking RMS on every family (fast helices 60-400x); on helix's ten training helices the
  # 29-coordinate model recovers hover 1 / 100. The predictor's coordinates cannot be controlled at
  # all (input-free marginal modes, mostly q_w). docs/stages/identify.md.
  control_observables: [{name: const}, {name: x}]
  relift_steps: 1    # steps: open-loop prediction lifts its own predicted state again every step (docs/stages/identify.md)
evaluate:
  figure_flight: test/fast_helix/tangent/0   # the figures show a flight of their own (paper: the first helix)
