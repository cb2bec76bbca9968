# @package _global_
# The protocol as the paper states it.
defaults:
  - override /simulate: paper
  - override /lift: paper
experiment: paper
identify:
  method: tls
