# Koopman-LQR: u = u_ref - K T (Xi(x) - Xi(x_ref)), the gain of design/lqr.npz; offset-free: regulated to the target of the estimated disturbance.
koopman_lqr:
  type: koopman_lqr
  estimator: none        # what it acts on: none (the measurement) | kalman (realistic world; docs/estimation.md)
  offset_free: true      # regulate to the steady-state target of the estimated disturbance
  feedforward: model     # u_ref: model (the identified model's input along the reference, pipeline/targets.py) | flatness (the vehicle's parameters)
