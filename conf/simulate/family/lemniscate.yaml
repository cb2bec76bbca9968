# Figure-8 (lemniscate of Gerono) in a randomly oriented plane (pipeline.trajectories.LemniscateFamily).
family: lemniscate
params:
  size: [1.5, 4.0]          # m, half-length a of the figure along its long axis
  aspect: [0.5, 1.0]        # width / length ratio b / a
  height: [0.0, 3.0]        # m climbed over the flight
  angular_rate: [0.3, 0.7]  # rad/s, path parameter rate (one figure-8 per 2 pi / w s)
