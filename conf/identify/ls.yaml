# Least squares (EDMDc): minimum-norm solution by the truncated SVD of Omega = [z, u].
defaults:
  - common
  - _self_
method: ls
