# Our weights (docs/experiments.md#the-attitude-loop): for an LQR on a double integrator the slow closed-loop
# pole sits near sqrt(q_angle / q_rate), so the paper's equal weights on angle and rate (1e3 I)
# put every loop's slow pole at ~1 rad/s. Here: translational ~sqrt(1e3/5e2) = 1.4 rad/s (the PID's
# outer loop is at 2 rad/s), roll/pitch ~sqrt(3e3/1e2) = 5.5 rad/s, yaw ~sqrt(7e3/4e2) = 4.2 rad/s.
# Yaw gets its own weights: with the earlier 2e3/1e2 (as roll/pitch) a yaw error left by the start
# transient on a fast tangent-heading helix still decayed 5-25 s later (one flight at 6x the PID's
# Euler error); a yaw weight alone (1e4) fixes that but spins the vehicle up when clipped motor
# commands turn into yaw torque (lost flights, 96/100 hover recoveries); the rate weight on
# omega_z (4e2) damps that. Chosen on the envelope model (80 held-out flights of four families,
# 100 hover trials) from a grid in which the neighbours (yaw 5e3-1e4, omega_z 4e2-4.5e2, roll/pitch
# 2e3-3e3) also lose no flight, recover 100/100 and stay within 0.9x the PID on every group.
defaults:
  - paper
  - _self_
q_diag: [1000., 1000., 1000., 500., 500., 500., 3000., 3000., 7000., 100., 100., 400.]   # [p (1/m^2), v (s^2/m^2), attitude (1/rad^2), omega (s^2/rad^2)]
