# Total least squares on Omega's numerical row space (Hemati et al. 2017); the rank is lowered to
# the largest well-posed one unless identify.rank fixes it. The paper's Algorithm 1.
defaults:
  - common
  - _self_
method: tls
