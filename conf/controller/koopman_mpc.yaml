# Koopman MPC (Korda & Mezic 2018): condensed QP on the lifted model, motor limits as hard
# constraints, the flatness reference previewed over the horizon; weights from design/lqr.npz.
koopman_mpc:
  type: koopman_mpc
  horizon: 20            # steps (x dt = 0.2 s)
  terminal: dare         # dare (DARE solution of the design) | stage (Q)
  model_residual: false  # include the model's residual on the reference in the prediction
  shortcut: true         # take the unconstrained minimiser when it respects the limits
  eps_abs: 1.0e-4        # OSQP absolute tolerance (N of thrust deviation)
  eps_rel: 1.0e-4        # OSQP relative tolerance
  max_iter: 4000         # OSQP iterations; a solve that hits it takes the fallback
  polishing: false       # OSQP active-set polishing (costs ~2x per solve)
  adaptive_rho_interval: 25  # OSQP iterations between step-size updates (fixed: deterministic)
