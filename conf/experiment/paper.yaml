# @package _global_
# The protocol as the paper states it.
defaults:
  - override /simulate: paper
  - override /lift: paper
  - override /identify: tls   # the paper's Algorithm 1
experiment: paper
design:
  # PD closed-loop data without excitation leaves several lifted modes at |lambda| ~ 1 with
  # numerically zero input coupling (docs/experiments.md); design on the stabilisable part.
  uncontrollable: exclude
