# The paper's set without the repeated p and pdot -> 29 coordinates.
defaults:
  - paper
  - _self_
dedup: true
