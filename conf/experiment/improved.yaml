# @package _global_
# Our default: see README "Experiments" for what changed against the paper and why.
defaults:
  - override /simulate: excited
  - override /lift: dedup
experiment: improved
identify:
  method: tls
