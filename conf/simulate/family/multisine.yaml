# Random smooth 3-D flights: horizontal cruise plus sines on every axis (pipeline.trajectories.MultisineFamily).
family: multisine
params:
  cruise_speed: [0.8, 2.0]          # m/s, horizontal drift speed (direction uniform)
  horizontal_amplitude: [0.3, 2.0]  # m, each horizontal sine (before the wobble cap)
  vertical_amplitude: [0.2, 1.0]    # m, each vertical sine
  frequency: [0.2, 1.2]             # rad/s, each sine
  n_components: 2                   # sines per axis
  max_wobble: 0.7                   # horizontal sine speed <= this fraction of the cruise speed
