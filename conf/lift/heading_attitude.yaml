# The heading frame (lift=heading's frame and window) with the state, the rotation matrix R (9),
# every degree-2 monomial of (q, omega) (28), the thrust axis's rate R hat(omega) e3 (3) and the
# drift part of its second derivative R hat(omega)^2 e3 (3): 57 coordinates. With R and
# identify.bilinear's products R kron u, the thrust term of v_dot = R e3 T / m - g e3 is exact; the
# monomials carry the quaternion kinematics q_dot = q (x) omega / 2 and the gyroscopic term
# omega x J omega, both quadratic; the products of the two thrust-axis rates with u carry the
# velocity update's dt^2 / 2 and dt^3 / 6 terms, the thrust turning with the axis over a step
# (docs/stages/evaluate.md#leave-one-family-out). The paper's sin(p), cos(p) and the rest of vec(R hat(omega))
# are left out: with them the H = 500 NRMSE of experiment=improved was 1.16 % instead of 0.52 %
# (docs/stages/identify.md).
defaults:
  - heading
  - _self_
observables:
  - {name: const}
  - {name: x}
  - {name: R}
  - {name: poly, coords: [q_w, q_x, q_y, q_z, omega_x, omega_y, omega_z], degree: 2}
  - {name: thrust_axis_rate}
  - {name: thrust_axis_rate2}
