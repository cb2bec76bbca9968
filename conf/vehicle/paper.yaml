# Table I of the paper. c_tau and the motor limits are not in the paper (docs/decisions/2026-12-18-paper-ambiguities.md).
mass: 0.18            # kg
inertia: [2.5e-4, 2.32e-4, 3.738e-4]   # kg m^2, diagonal J
arm_length: 0.086     # m, the paper's l
c_tau: 0.013          # m, rotor drag-torque constant (data-driven MPC simulator the paper cites)
gravity: 9.81         # m/s^2
motor_thrust_min: 0.0 # N
motor_thrust_max: null  # N; null = m g / 2 per motor (total thrust-to-weight 2)
