# The symmetric lifting (README, "Symmetry"): the dedup set plus the rotation matrix R
# (29 + 9 = 38 coordinates), evaluated in the frame of an anchor state that sits at its position
# and turns with its heading, so one model serves every heading and place.
defaults:
  - dedup
  - _self_
observables:
  - {name: const}
  - {name: x}
  - {name: p}
  - {name: pdot}
  - {name: sin_p}
  - {name: cos_p}
  - {name: R_omega}
  - {name: R}
frame: heading
frame_window: 300
