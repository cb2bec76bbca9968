# The paper's world: the rigid body alone, the controllers and the records see the true state.
# Every effect of pipeline/world.py at its neutral value (docs/world.md).
name: ideal
wind: {speed: 0.0, direction_deg: 0.0, turbulence: false, altitude: 3.048}
drag: [0.0, 0.0, 0.0]
motors: {time_constant: 0.0, thrust_coefficient: 1.0e-7, speed_min: null, speed_max: null}
latency_steps: 0
sensors:
  noise: {position: 0.0, velocity: 0.0, attitude: 0.0, angular_velocity: 0.0}
  bias_walk: {position: 0.0, velocity: 0.0, attitude: 0.0, angular_velocity: 0.0}
payload: {time: null, mass: 0.0, inertia: [0.0, 0.0, 0.0]}
motor_fault: {time: null, motor: 0, efficiency: 1.0}
