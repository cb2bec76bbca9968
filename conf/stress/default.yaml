# `make stress` (stages.stress): where the motor limits bind, and a vehicle that is not the one the
# models and controllers were built for. Not part of `make reproduce`.
fast:                      # very fast flights
  n_flights: 20
  family: helix            # trajectory family of pipeline.trajectories
  yaw_mode: zero
  duration: 10.0           # s
  score_after: 2.0         # s left out of the tracking RMS (start transient)
  ranges:                  # the family's parameter ranges
    radius: [1.0, 3.0]         # m
    height: [1.0, 6.0]         # m climbed over the flight
    angular_rate: [1.8, 2.3]   # rad/s: up to 6.9 m/s; at 3 m and 2.3 rad/s the feedforward needs ~1.8 m g
  offset: {position: 0.5, velocity: 0.0, attitude_deg: 10.0, angular_velocity: 0.5}   # initial error: m, m/s, deg, rad/s
hover:                     # hover recovery from large offsets
  n_trials: 100
  duration: 10.0           # s
  random_heading: true     # hover heading of each trial ~ U[-pi, pi) (false: heading 0)
  offset: {position: 2.0, velocity: 0.0, attitude_deg: 60.0, angular_velocity: 4.0}   # m, m/s, deg, rad/s
  success_position: 0.05   # m, final position error for a success
  success_attitude_deg: 2.0  # deg, final attitude error for a success
mismatch:                  # the true vehicle heavier and slower to turn than the nominal one everything was built for
  mass_scale: 1.2          # true mass / nominal (a payload); the motors and their limits stay nominal
  inertia_scale: 1.3       # true inertia / nominal, every axis
  flights:                 # held-out-like flights, references from the nominal vehicle
    n_flights: 20
    family: helix
    yaw_mode: tangent
    duration: 10.0         # s
    score_after: 5.0       # s left out of the tracking RMS (start transient), as evaluate
    ranges: {radius: [1.0, 5.0], height: [1.0, 6.0], angular_rate: [0.3, 0.8]}   # the helix family's
    offset: {position: 0.0, velocity: 0.0, attitude_deg: 0.0, angular_velocity: 0.0}
  hover:                   # evaluate's hover recovery on the mismatched vehicle
    n_trials: 100
    duration: 10.0         # s
    random_heading: true
    offset: {position: 1.0, velocity: 0.0, attitude_deg: 30.0, angular_velocity: 2.0}
    success_position: 0.05
    success_attitude_deg: 2.0
online:                    # a vehicle that changes in flight (docs/online.md): stress/online.{csv,md,mcap}
  n_flights: 20            # flights per scenario and controller (the same references for each)
  family: helix            # slow held-out-like helices, references and feedforward from the nominal vehicle
  yaw_mode: tangent
  duration: 20.0           # s
  ranges: {radius: [1.0, 5.0], height: [1.0, 6.0], angular_rate: [0.3, 0.8]}
  change_at: 10.0          # s: payload added / dropped, motor fault (the larger vehicle differs from t = 0)
  settle: 3.0              # s after the start and after the change left out of pos_rms_before / pos_rms_after
  tolerance: 0.02          # m: recovery_time_s = time after the change until |p - p_ref| stays below this
  payload_scale: 1.3       # mass and inertia with the payload / nominal
  fault_motor: 0
  fault_efficiencies: [0.8, 0.6]   # share of its thrust the failed motor keeps
  large_vehicle:           # a vehicle `size` times as long and heavy, flown from the nominal model
    size: 1.5
    mass_exponent: 1.0     # mass ~ size (geometric similarity, 3, loses every controller: docs/online.md)
    inertia_exponent: 3.0  # inertia ~ mass length^2; arm and rotor torque constant ~ size, thrust-to-weight kept
  mcap_flights: 20         # flights per scenario written to stress/online.mcap, every controller and the online model's channel (20: all)
  controllers:             # side by side (options of the controller registry; estimator: options of the estimator group)
    frozen: {type: koopman_lqr, estimator: none, offset_free: false}    # the identified model, fixed
    offset_free: {type: koopman_lqr, estimator: kalman, offset_free: true}   # disturbance-estimating Koopman-LQR
    online: {type: online_lqr}   # parameters: conf/controller/online_lqr.yaml's defaults (pipeline.online.OnlineSettings)
