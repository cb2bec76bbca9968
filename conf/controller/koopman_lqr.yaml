# Koopman-LQR: u = u_ref - K T (Xi(x) - Xi(x_ref)), the gain of design/lqr.npz.
koopman_lqr:
  type: koopman_lqr
  feedforward: model   # u_ref: model (the identified model's input along the reference, pipeline/targets.py) | flatness (the vehicle's parameters)
