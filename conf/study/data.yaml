# @package _global_
# Study: data and excitation (docs/sweeps.md#studies): training flights x motor dither amplitude x
# seeds = 5 x 4 x 2 = 40 jobs on the setup of light.yaml (least squares, 29 observables).
#   python -m stages.reproduce -m study=data hydra/launcher=local   (what `make studies` runs)
defaults:
  - light
  - _self_
sweep_name: data
hydra:
  sweeper:
    params:
      simulate.train.n_per_case: 5,10,20,40,80   # training helices
      simulate.excitation.amplitude: 0,0.025,0.05,0.1   # N per motor, held 5 steps
      seed: 0,1
