# The heading-frame lifting (lift=heading, 29 coordinates) plus the rotation matrix R (9) and every
# degree-2 monomial of (q, omega) (28): 66 coordinates. With R the translational dynamics are linear
# given the thrust (v_dot = R e3 T / m - g e3, the product R e3 T being identify.bilinear's job);
# the monomials carry the quaternion kinematics q_dot = q (x) omega / 2 and the gyroscopic term
# omega x J omega, both quadratic. README, "Bilinear input terms", says what each part buys.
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
  - {name: poly, coords: [q_w, q_x, q_y, q_z, omega_x, omega_y, omega_z], degree: 2}
