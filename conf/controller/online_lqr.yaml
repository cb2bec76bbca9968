# Online Koopman-LQR (pipeline.online): the controllers' model refitted in flight by recursive
# EDMDc and the LQR redesigned every redesign_every steps; docs/online.md says what each key does
# and how the defaults were measured.
online_lqr:
  type: online_lqr
  # the recursive fit (pipeline.online.RecursiveSettings)
  forgetting: 0.95           # lambda: weight of a snapshot one update old (memory 1 / (1 - lambda) = 20 steps along the regressor; docs/online.md: with 0.995 a motor at 80 % stayed 5 cm off, with 0.98 one at 60 % 1.3 cm)
  mode: directional          # directional (forget only along the incoming regressor) | exponential
  prior_weight: 1000.0       # weight of the identified model, in snapshots of unit scaled regressor; also what a reset restores
  min_excitation: 1.0e-6     # excitation test: skip a snapshot whose scaled regressor moved less (RMS per column) since the last one used
  max_change: .inf           # bound on the scaled coefficients' change per snapshot (Frobenius); .inf: no bound
  reset_condition: 1.0e12    # reset the information when (max |R_ii| / min |R_ii|)^2 exceeds this
  reset_error: .inf          # reset the information when the RMS scaled a-priori error exceeds this; .inf: never
  # the redesign (pipeline.online.OnlineSettings)
  redesign_every: 10         # N: steps between redesigns
  apply_after: 1             # steps from a redesign to the swap of its gain
  max_closed_loop_radius: 0.99999   # stability check on the new model's closed loop
  feedforward: true          # cancel the model's one-step error on the reference (learned hover thrust)
