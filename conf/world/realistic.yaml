# A world a small vehicle flies in (docs/world.md has the sources of every value).
name: realistic
wind:
  speed: 5.0             # m/s mean wind (also the turbulence's W20): 0.5 N on the body at hover with drag 0.1 N/(m/s)
  direction_deg: null    # deg the wind blows towards, from world x; null = drawn per flight, uniform
  turbulence: true       # Dryden turbulence, MIL-F-8785C low-altitude form, seeded per flight
  altitude: 3.048        # m, where the turbulence scales are taken (10 ft, the model's lowest)
drag: [0.1, 0.1, 0.05]   # N/(m/s), linear body + rotor drag along body x, y, z (0.56, 0.56, 0.28 1/s mass-normalised)
motors:
  time_constant: 0.03    # s, first-order rotor-speed lag
  thrust_coefficient: 1.0e-7  # N/(rad/s)^2: hover at 2,100 rad/s (20,000 rpm)
  speed_min: null        # rad/s; null = that of vehicle.motor_thrust_min
  speed_max: null        # rad/s; null = that of the vehicle's thrust limit (2,970 rad/s)
latency_steps: 1         # steps (10 ms) from measurement to applied command
sensors:                 # motion capture (position, attitude) + IMU (rates) + estimator velocity, 1 sigma per sample
  noise: {position: 0.005, velocity: 0.01, attitude: 0.005, angular_velocity: 0.01}   # m, m/s, rad, rad/s
  bias_walk: {position: 1.0e-4, velocity: 2.0e-4, attitude: 2.0e-4, angular_velocity: 5.0e-4}   # unit/sqrt(s) random walk from zero
payload: {time: null, mass: 0.0, inertia: [0.0, 0.0, 0.0]}   # s (null = never), kg, kg m^2 added
motor_fault: {time: null, motor: 0, efficiency: 1.0}          # s (null = never), which motor, thrust fraction
