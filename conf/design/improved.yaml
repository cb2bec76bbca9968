# Our weights (README "The attitude loop"): for an LQR on a double integrator the slow closed-loop
# pole sits near sqrt(q_angle / q_rate), so the paper's equal weights on angle and rate (1e3 I)
# put every loop's slow pole at ~1 rad/s. Here: translational ~sqrt(1e3/5e2) = 1.4 rad/s (the PID's
# outer loop is at 2 rad/s), attitude ~sqrt(2e3/1e2) = 4.5 rad/s. Chosen on the envelope model
# (80 held-out flights, four families): stiffer attitude weights (3e3 on attitude with 3 or 30 on
# the rates) track helices tighter but lose 4-14 of the 80 flights, mostly fast helices.
defaults:
  - paper
  - _self_
q_diag: [1000., 1000., 1000., 500., 500., 500., 2000., 2000., 2000., 100., 100., 100.]   # [p (1/m^2), v (s^2/m^2), attitude (1/rad^2), omega (s^2/rad^2)]
