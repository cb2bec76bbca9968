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
frame: world        # world (as recorded) | heading (frame at an anchor state, turning with its heading)
frame_window: 200   # steps: with frame=heading, each training pair is lifted in the frame of the state up to this many steps before it
smooth:             # the training records smoothed along time before lifting (pipeline.noise.Smoother; docs/world.md)
  method: none      # none (as recorded) | savgol (Savitzky-Golay, zero phase)
  window: 11        # samples per window (odd)
  order: 3          # polynomial degree
