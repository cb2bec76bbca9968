# @package _global_
# Our default; README "Experiments" says what changed against the paper and why.
defaults:
  - override /simulate: excited
  - override /lift: dedup
  - override /design: improved
experiment: improved
simulate:
  n_trajectories: 20   # training flights; the 3 held-out flights are the paper experiment's
identify:
  method: ls
