# @package _global_
# Our default; README "Experiments" says what changed against the paper and why.
defaults:
  - override /simulate: envelope
  - override /lift: heading_attitude
  - override /identify: ls
  - override /design: improved
experiment: improved
identify:
  # The entries of R times each motor thrust, about hover (README, "Bilinear input terms"): the
  # thrust direction R e3 and the torques' effect on dR/dt. (A, B) stay the hover linearisation
  # that design uses; prediction adds N ((R - I) kron (u - u_hover)).
  bilinear: ["R[0,0]", "R[1,0]", "R[2,0]", "R[0,1]", "R[1,1]", "R[2,1]", "R[0,2]", "R[1,2]", "R[2,2]"]
  # The controllers' model: the lift=heading coordinates (29) of the same lifted data, linear.
  # The 66-coordinate predictor has input-free marginal modes (|lambda| ~ 1.0007, mostly q_w:
  # the unit-quaternion constraint leaves directions the data never excites) that no LQR can
  # stabilise (README, "Bilinear input terms").
  control_observables:
    - {name: const}
    - {name: x}
    - {name: p}
    - {name: pdot}
    - {name: sin_p}
    - {name: cos_p}
    - {name: R_omega}
evaluate:
  relift_steps: 1    # steps: open-loop prediction lifts its own predicted state again every step (README, "Bilinear input terms")
