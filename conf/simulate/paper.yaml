# The paper's data protocol: five PD-tracked helices, 30 s at dt = 0.01 s, no input excitation.
defaults:   # simulate.families.<name>: {family, params}, one file each in family/; train/test pick from them
  - family@families.helix: helix
  - family@families.fast_helix: fast_helix
  - family@families.lemniscate: lemniscate
  - family@families.multisine: multisine
  - _self_
duration: 30.0           # s, every flight
dt: 0.01                 # s
train:                   # training mixture: every family x yaw mode below, n_per_case flights each
  families: [helix]      # names in simulate.families
  yaw_modes: [zero]      # zero | constant | tangent | sweep (paper does not say; zero)
  n_per_case: 5          # flights per (family, yaw mode)
  counts: {}             # family name -> flights per yaw mode, overriding n_per_case (mixture weights)
test:                    # held-out flights, each from its own seed stream (never excited)
  families: [helix]
  yaw_modes: [zero]
  n_per_case: 3
  counts: {}
mcap_flights_per_case: 1 # flights of each (split, family, heading) written to trajectories.mcap; null = all (the npz has all)
yaw:
  sweep_rate: [0.1, 0.3] # rad/s, |turn rate| of the sweep heading (random sign); yaw0 ~ U[-pi, pi)
pd:
  position_omega_n: 2.0   # rad/s
  position_zeta: 1.0
  attitude_omega_n: 25.0  # rad/s
  attitude_zeta: 0.9
excitation:
  amplitude: 0.0          # N per motor; 0 = off (paper protocol)
  hold_steps: 1
  distribution: uniform   # uniform | gaussian
mcap: true               # write trajectories.mcap (Foxglove); the studies' sweeps switch it off
mcap_period: 0.03        # s between states recorded in trajectories.mcap (nearest whole number of steps); the npz has every step
measurement_noise:       # Gaussian noise on the recorded states of the training flights (pipeline.noise)
  level: 0.0              # multiplier of every std below; 0 = off (paper protocol)
  std:                    # per component at level 1; attitude as a body rotation vector
    position: 0.005       # m
    velocity: 0.01        # m/s
    attitude: 0.005       # rad
    angular_velocity: 0.01  # rad/s
record_input: commanded  # the thrusts the records (`u`) hold: commanded (what the flight computer sent) | rotor (k_f omega^2 of the measured rotor speeds, e.g. ESC telemetry; the same in world=ideal); docs/world.md
