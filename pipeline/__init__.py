"""koopman-quad domain library: dynamics, trajectories, controllers, observables, regression,
control design, metrics and artifact I/O, as pure functions and small classes.

Nothing in this package knows about Hydra or file-system layout; `stages/` does.
"""
