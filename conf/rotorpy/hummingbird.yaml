# Flights in rotorpy (optional extra `rotorpy`; docs/ingest.md "rotorpy"): our references (the
# simulate section's families, splits, duration, dt, seed) flown by rotorpy's SE3 controller.
vehicle: hummingbird   # hummingbird (AscTec, 0.5 kg) | crazyflie
aero: true             # rotor and frame aerodynamics (rotorpy's default)
tau_m: null            # s, motor time constant; null = the vehicle's (Hummingbird 5 ms); 0 is not allowed (rotorpy divides by it)
dither: 0.05           # training flights: commanded rotor speeds times 1 + U(-dither, dither)...
hold_steps: 5          # ...redrawn every this many steps
wind: [0.0, 0.0, 0.0]  # m/s, constant wind (world frame)
