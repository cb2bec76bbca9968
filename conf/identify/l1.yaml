# L1-regularised least squares (lasso on the column-scaled coefficients) by FISTA.
defaults:
  - common
  - _self_
method: l1
l1:
  alpha: 1.0e-3      # L1 weight on unit-norm columns (dimensionless; >= 1 gives K = 0)
  max_iter: 5000     # FISTA iterations; at alpha = 1e-4 it needs more
  tol: 1.0e-10       # stop when the duality gap <= tol ||Z+ S||_F^2
