# Real-time-iteration MPC on the bilinear lifted predictor (pipeline/bilinear_mpc.py; docs/paper.md
# "Control on the lifted predictor"): each step one Gauss-Newton iteration of the nonlinear MPC,
# the bilinear model linearised along the shifted previous plan; motor limits as hard constraints
# (OSQP, warm-started); weights Q_physical and R of design/lqr.npz, terminal weight the DARE of the
# predictor's hover linearisation.
bilinear_mpc:
  type: bilinear_mpc
  horizon: 20            # steps (0.2 s); the QP has 4 x 20 variables (10: less chatter, 2.4x the position RMS: docs/paper.md)
  iterations: 1          # Gauss-Newton iterations per step (1: the real-time iteration)
  unit_quaternion: true  # each predicted quaternion normalised before it is lifted again (as evaluate's re-lifted prediction)
  feedforward: model     # model (the predictor's own input along the reference) | flatness (vehicle parameters)
  eps_abs: 1.0e-5        # OSQP absolute tolerance
  eps_rel: 1.0e-5        # OSQP relative tolerance
  max_iter: 4000         # OSQP iterations; a solve that hits it takes the fallback
  polishing: false       # OSQP active-set polishing
  adaptive_rho_interval: 25  # OSQP iterations between step-size updates (fixed: deterministic)
