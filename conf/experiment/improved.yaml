# @package _global_
# Our default; README "Experiments" says what changed against the paper and why.
defaults:
  - override /simulate: envelope
  - override /lift: heading
  - override /design: improved
experiment: improved
identify:
  method: ls
