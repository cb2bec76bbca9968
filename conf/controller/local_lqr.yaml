# LQR on the true model's hover linearisation, with the design's Q and R.
local_lqr:
  type: local_lqr
  estimator: kalman      # what it acts on (conf/estimator/; docs/estimation.md)
