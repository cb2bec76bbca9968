# @package _global_
# experiment=improved flown in the realistic world (conf/world/realistic.yaml, docs/world.md):
# training flights and their records, held-out flights, closed loop and hover recovery.
defaults:
  - improved
  - override /world: realistic
  - _self_
experiment: realistic
simulate:
  # The records hold the rotors' thrusts (ESC telemetry): with the commanded thrusts, behind one
  # step of latency and 30 ms of motor lag, every fit measured (ls on raw and on smoothed records)
  # had a predictor spectral radius >= 1.16 and predictions that blow up; with the rotors' thrusts
  # least squares predicts the held-out flights at 21.8 % mean NRMSE (H = 150) against the true state
  # (docs/decisions/2026-12-18-realistic-world.md).
  record_input: rotor
  pd:
    # The data controller's attitude loop at the paper protocol's 25 rad/s is unstable behind
    # 30 ms of motor lag, one step of latency and sensor noise (hover: 23 m position RMS after
    # 5 s, 10 flights); at 15 rad/s it holds hover (0.72 m RMS, the mean wind's offset of a PD).
    attitude_omega_n: 15.0
