# Q = 1e3 I on the 12 physical states [p, v, attitude, omega], R = I_4 (paper).
q_diag: [1000., 1000., 1000., 1000., 1000., 1000., 1000., 1000., 1000., 1000., 1000., 1000.]
r_diag: [1., 1., 1., 1.]
pbh_tol: 1.0e-9
# What to do with marginal/unstable modes that fail the PBH stabilisability test:
# error (stop, naming them) | exclude (design on the stabilisable part; they stay in the spectrum)
uncontrollable: error
n_modes: 6              # slowest closed-loop modes listed in design/modes.md (model and true vehicle at hover)
