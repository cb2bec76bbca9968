# @package _global_
# experiment=improved flown in the realistic world (conf/world/realistic.yaml, docs/world.md):
# training flights and their records, held-out flights, closed loop and hover recovery.
defaults:
  - improved
  - override /world: realistic
  - _self_
experiment: realistic
simulate:
  pd:
    # The data controller's attitude loop at the paper protocol's 25 rad/s is unstable behind
    # 30 ms of motor lag, one step of latency and sensor noise (hover: 23 m position RMS after
    # 5 s, 10 flights); at 15 rad/s it holds hover (0.72 m RMS, the mean wind's offset of a PD).
    attitude_omega_n: 15.0
