# Fast helices: up to 1.5 rad/s about the axis, ~4.5 m/s and ~35 deg tilt (HelixFamily, other ranges).
family: helix
params:
  radius: [1.0, 3.0]        # m, uniform
  height: [1.0, 6.0]        # m climbed over the flight, uniform
  angular_rate: [1.0, 1.5]  # rad/s, uniform
