# Eq. (lift) of the paper as written: [1, x, p, pdot, sin(p), cos(p), vec(R omega_hat)] -> 35 coordinates.
observables:
  - {name: const}
  - {name: x}
  - {name: p}
  - {name: pdot}
  - {name: sin_p}
  - {name: cos_p}
  - {name: R_omega}
dedup: false
