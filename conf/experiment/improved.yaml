# @package _global_
# Our default; README "Experiments" says what changed against the paper and why.
defaults:
  - override /simulate: envelope
  - override /lift: heading
  - override /identify: ls
  - override /design: improved
experiment: improved
evaluate:
  relift_steps: 10   # steps: open-loop prediction lifts its own predicted state again every 0.1 s (README, Results)
