# @package _global_
# No study preset: a multirun (-m) is named after the experiment, its jobs go to
# artifacts/sweeps/<sweep_name>/<swept overrides>/ (docs/sweeps.md).
sweep_name: ${experiment}
