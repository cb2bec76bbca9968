# Steady-state Kalman filter on the controllers' identified model with a constant disturbance
# (centre-of-mass and angular acceleration, the model's kinematic error) as augmented state: offset-free estimation
# (pipeline.estimation.DisturbanceKalman, docs/estimation.md).
kalman:
  type: kalman
  covariance: residuals    # residuals: W and V from the one-step residuals of the training records | config: the stds below
  measurement_std: ${world.sensors.noise}   # m, m/s, rad, rad/s: the world's sensor noise (covariance: config; with residuals where the records identify none)
  process_std: {position: 1.0e-5, velocity: 1.0e-3, attitude: 1.0e-5, angular_velocity: 1.0e-2}  # one-step model error, same units (likewise)
  disturbance_std: {force: 0.7, torque: 1.5, position: 0.01, attitude: 0.01}   # random walk per sqrt(s): m/s^2, rad/s^2, m/s, rad/s; 0 leaves the channel out
  input_delay: ${world.latency_steps}   # steps between a command and its effect (actuator latency): the world's; the controller gets the estimate that far ahead
  motor_time_constant: ${world.motors.time_constant}   # s, the rotors' thrust lag behind the command: the world's; 0 = none
