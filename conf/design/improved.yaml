# Our weights (README "The attitude loop"): for an LQR on a double integrator the slow closed-loop
# pole sits near sqrt(q_angle / q_rate), so the paper's equal weights on angle and rate (1e3 I)
# put every loop's slow pole at ~1 rad/s. Here: translational slow pole ~sqrt(1e3/3e2) = 1.8 rad/s
# (the PID's outer loop is at 2 rad/s), attitude ~sqrt(3e3/3) = 32 rad/s (the PID's inner loop: 20).
defaults:
  - paper
  - _self_
q_diag: [1000., 1000., 1000., 300., 300., 300., 3000., 3000., 3000., 3., 3., 3.]   # [p (1/m^2), v (s^2/m^2), attitude (1/rad^2), omega (s^2/rad^2)]
