# Settings every source shares; each conf/ingest/<source>.yaml includes them (docs/ingest.md).
files: []            # recordings to bring in (paths relative to the working folder); their flights train the model...
test_files: []       # ...and these are held out (scored by evaluate)
test_every: 0        # also hold out every k-th flight cut from `files` (0 = none)
dt: ${simulate.dt}   # s, the model's step: every stream is resampled to it
flight_duration: 4.0 # s, each gap-free piece is cut into flights of this length (the artifact holds flights of one length); shorter remainders are left out
max_gap: 0.05        # s, longest gap between two samples of any stream inside a flight (longer: the recording is split there)
max_jump: 0.5        # m, largest position step between two grid points (an estimator reset: split)
max_attitude_jump: 0.5  # rad, largest attitude change between two grid points (split)
reference_window: 21  # steps (odd, >= 7) of the degree-5 local polynomial fit through which the recorded flat outputs are differentiated into references (docs/ingest.md)
conventions:
  world: enu         # enu (ROS REP 103, ours) | ned (PX4)
  body: flu          # flu (ROS, ours) | frd (PX4): body rates and the mixer are in it
  quaternion: wxyz   # wxyz | xyzw (CSV columns; ROS and PX4 name their fields)
  velocity_frame: world  # world | body (nav_msgs/Odometry's twist is in the body frame)
  time_scale: 1.0    # s per source time unit (1.0e-6 for PX4's microseconds)
  length_scale: 1.0  # m per source length unit
  angular_velocity_scale: 1.0  # rad/s per source body-rate unit
input:
  kind: thrust       # thrust (N) | rotor_speed (rad/s) | normalized (command in [0, 1])
  thrust_coefficient: null  # N/(rad/s)^2: T = k w^2 (rotor_speed)
  thrust_max: null   # N per motor at command 1 (normalized); null = the commands stay in their own unit
  curve: 0.0         # quadratic share of the normalised thrust curve, T = thrust_max (curve c^2 + (1 - curve) c) (PX4 THR_MDL_FAC)
  mixer: null        # 4 rows [F, tau_x, tau_y, tau_z] per unit thrust of each source motor, in conventions.body; null = our X layout and motor order
vehicle:             # what is known of the vehicle; null = unknown (estimated where the pipeline needs it, docs/ingest.md)
  mass: null         # kg; null: from the hover thrust (inputs in N), else unknown
  inertia: null      # kg m^2, diagonal; needed by closed-loop scoring only
  arm_length: null   # m; null: from input.mixer
  c_tau: null        # m; null: from input.mixer
  gravity: 9.81      # m/s^2
  motor_thrust_min: 0.0   # N
  motor_thrust_max: null  # N; null = m g / 2
  hover_input: null  # per-motor input at hover, in the input's unit; null = mass g / 4, or estimated from the flights
ros2:
  odometry: /odom    # nav_msgs/msg/Odometry; null: pose + twist below
  pose: null         # geometry_msgs/msg/PoseStamped
  twist: null        # geometry_msgs/msg/TwistStamped
  imu: null          # sensor_msgs/msg/Imu: body rates from the gyro
  input: /thrusts    # actuator topic, e.g. /fmu/out/actuator_motors (px4_msgs/msg/ActuatorMotors)
  input_field: data  # its numeric array field (ActuatorMotors: control), first four entries
  stamp: header      # header (header.stamp, px4 timestamp, else log time) | log (the bag's log time)
ulog:
  odometry: vehicle_odometry   # null: local_position + attitude + angular_velocity
  local_position: vehicle_local_position
  attitude: vehicle_attitude
  angular_velocity: vehicle_angular_velocity
  input: actuator_motors
csv:
  columns:
    time: [t]
    position: [p_x, p_y, p_z]
    velocity: [v_x, v_y, v_z]
    attitude: [q_w, q_x, q_y, q_z]
    angular_velocity: [omega_x, omega_y, omega_z]
    input: [T0, T1, T2, T3]
