# Nominal DMDc baseline: least squares on the 13 state coordinates alone (identity observables),
# whatever the lift stage's observables were.
defaults:
  - common
  - _self_
method: dmdc
