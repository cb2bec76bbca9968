# LQR on the true model's hover linearisation, with the design's Q and R.
local_lqr:
  type: local_lqr
  estimator: none        # what it acts on: none (the measurement) | kalman (realistic world; docs/estimation.md)
