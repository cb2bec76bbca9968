# Paper protocol plus zero-mean motor-thrust dither, which makes the input persistently exciting.
defaults:
  - paper
  - _self_
excitation:
  amplitude: 0.05   # N per motor (about 11 % of hover thrust)
  hold_steps: 5
  distribution: uniform
