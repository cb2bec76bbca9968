# @package _global_
# Study: measurement noise on the recorded training states against the choice of regression
# (docs/sweeps.md#studies): 3 methods x 6 noise levels x 3 seeds = 54 jobs on the setup of light.yaml.
#   python -m stages.reproduce -m study=noise hydra/launcher=local   (what `make studies` runs)
# simulate and lift run once per (noise level, seed); the three methods share them (stage cache).
defaults:
  - light
  - _self_
sweep_name: noise
hydra:
  sweeper:
    params:
      identify: ls,tls,l1
      simulate.measurement_noise.level: 0,1,2,4,8,16   # x (5 mm, 1 cm/s, 5 mrad, 0.01 rad/s)
      seed: 0,1,2
