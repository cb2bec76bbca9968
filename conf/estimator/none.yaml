# The raw measurement: the controller acts on what the sensors report.
none:
  type: none
