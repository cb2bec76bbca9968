# Koopman MPC (Korda & Mezic 2018): condensed QP on the lifted model, motor limits as hard
# constraints, the flatness reference previewed over the horizon; weights from design/lqr.npz.
koopman_mpc:
  type: koopman_mpc
  estimator: none        # what it acts on: none (the measurement) | kalman (realistic world; docs/estimation.md)
  offset_free: true      # plan to the steady-state target of the estimated disturbance, limits shifted by it
  feedforward: model     # u_ref: model (the identified model's input along the reference, pipeline/targets.py) | flatness (the vehicle's parameters)
  horizon: 24            # decision moves (the QP has 4 x 24 variables)
  block_from: 12         # moves 0..11 last one step each ...
  block_steps: 6         # ... the later 12 six steps each: 12 + 72 = 84 steps (0.84 s) of prediction (docs/stages/evaluate.md#koopman-mpc)
  terminal: dare         # dare (DARE solution of the design) | stage (Q)
  model_residual: false  # include the model's residual on the reference in the prediction
  shortcut: true         # take the unconstrained minimiser when it respects the limits
  eps_abs: 1.0e-5        # OSQP absolute tolerance (bench: first move within ~1e-2 N of Clarabel's at p99)
  eps_rel: 1.0e-5        # OSQP relative tolerance
  max_iter: 4000         # OSQP iterations; a solve that hits it takes the fallback
  polishing: false       # OSQP active-set polishing (its C code prints a line when there is nothing to polish)
  adaptive_rho_interval: 25  # OSQP iterations between step-size updates (fixed: deterministic)
