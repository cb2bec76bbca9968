# The whole flight envelope: four families x four heading modes, trained with motor dither.
defaults:
  - excited
  - _self_
train:                   # yaw-rate modes (tangent, sweep) are left out: they cost accuracy (docs/stages/lift.md)
  families: [helix, fast_helix, lemniscate, multisine]
  yaw_modes: [zero, constant]
  n_per_case: 4          # 32 training flights
test:
  families: [helix, fast_helix, lemniscate, multisine]
  yaw_modes: [zero, constant, tangent, sweep]
  n_per_case: 5          # 80 held-out flights: 20 per family, 20 per heading mode
