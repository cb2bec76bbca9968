# @package _global_
# Helices only, predicted as well as we can: the paper's claim (Table II) tested on 20 held-out
# helices at every heading mode, with the rotation matrix in the lifting (lift=heading_rotation)
# and the prediction re-lifted every step. README "Results" says what it gives and what it does not.
defaults:
  - override /simulate: excited
  - override /lift: heading_rotation
  - override /identify: ls
  - override /controller: [koopman_lqr]   # the model-free baselines are flown in experiment=improved
experiment: helix
design:
  # Ten helices leave a few marginal modes (|lambda| ~ 1.002, mostly q_w) with no input coupling
  # (PBH margin ~5e-10); design on the stabilisable part, as experiment=paper does.
  uncontrollable: exclude
simulate:
  train:
    families: [helix]
    yaw_modes: [zero, constant]
    n_per_case: 5        # 10 training flights
  test:
    families: [helix]
    yaw_modes: [zero, constant, tangent, sweep]
    n_per_case: 5        # 20 held-out helices
evaluate:
  relift_steps: 1        # steps: re-lift the predicted state every step (best at H = 150 on helices)
