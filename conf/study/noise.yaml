# @package _global_
# Study: measurement noise on the recorded training states against the choice of regression
# (README "Studies"): 3 methods x 6 noise levels x 3 seeds = 54 jobs on the `improved` data.
#   python -m stages.reproduce -m study=noise hydra/launcher=local   (what `make studies` runs)
# simulate and lift run once per (noise level, seed): identify's sweep shares them (stage cache).
sweep_name: noise
simulate:
  mcap: false              # 18 recordings nobody opens; writing them is most of simulate's time
design:
  uncontrollable: exclude  # score every fit, also one whose marginal modes the inputs do not reach
evaluate:                  # lighter than the default: NRMSE in full, the Koopman-LQR alone in closed loop
  n_windows: 50
  max_horizon: 200
  controllers: [koopman_lqr]
  closed_loop_duration: 10.0
  hover_recovery: {n_trials: 20, duration: 10.0}
  figures: false
  mcap: false
hydra:
  sweeper:
    params:
      identify.method: ls,tls,l1
      simulate.measurement_noise.level: 0,1,2,4,8,16   # x (5 mm, 1 cm/s, 5 mrad, 0.01 rad/s)
      seed: 0,1,2
