# Koopman MPC (Korda & Mezic 2018): condensed QP on the lifted model, motor limits as hard
# constraints, the flatness reference previewed over the horizon; weights from design/lqr.npz.
koopman_mpc:
  type: koopman_mpc
  horizon: 20            # decision moves (the QP has 4 x 20 variables)
  block_from: 10         # moves 0..9 last one step each ...
  block_steps: 5         # ... the later 10 five steps each: 10 + 50 = 60 steps (0.6 s) of prediction, long enough to stop a yaw spin-up
  terminal: dare         # dare (DARE solution of the design) | stage (Q)
  model_residual: false  # include the model's residual on the reference in the prediction
  shortcut: true         # take the unconstrained minimiser when it respects the limits
  eps_abs: 1.0e-5        # OSQP absolute tolerance (bench: first move within ~1e-2 N of Clarabel's at p99)
  eps_rel: 1.0e-5        # OSQP relative tolerance
  max_iter: 4000         # OSQP iterations; a solve that hits it takes the fallback
  polishing: false       # OSQP active-set polishing (its C code prints a line when there is nothing to polish)
  adaptive_rho_interval: 25  # OSQP iterations between step-size updates (fixed: deterministic)
