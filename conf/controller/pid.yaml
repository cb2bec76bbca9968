# Cascaded PID baseline (pipeline.controllers.CascadedPID), the paper's "typical PID".
pid:
  type: pid            # registry name (pipeline.controller_registry)
  estimator: none      # what it acts on: the raw measurement flies it better than the filter (docs/estimation.md)
  position_kp: 4.0     # 1/s^2
  position_ki: 0.5     # 1/s^3
  position_kd: 4.0     # 1/s
  attitude_kp: 400.0   # 1/s^2 (per unit inertia)
  attitude_ki: 20.0    # 1/s^3
  attitude_kd: 36.0    # 1/s
  position_integral_limit: 2.0   # m s
  attitude_integral_limit: 0.2   # rad s
  max_tilt: 0.7        # rad
