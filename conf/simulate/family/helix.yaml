# Helices about the world z axis, the paper's data set (pipeline.trajectories.HelixFamily).
family: helix
params:
  radius: [1.0, 5.0]        # m, uniform (paper: 1-5 m)
  height: [1.0, 6.0]        # m climbed over the flight, uniform (paper: "height" 1-6)
  angular_rate: [0.3, 0.8]  # rad/s, uniform (paper does not say)
