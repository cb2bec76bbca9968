# The heading-frame lifting (lift=heading, 29 coordinates) plus the rotation matrix R (9): R_omega
# = R hat(omega) is dR/dt, so with R in the lifting the attitude kinematics close linearly. Predicts
# best (docs/stages/lift.md), but its Koopman-LQR is less robust (docs/experiments.md); not the default.
defaults:
  - heading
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
