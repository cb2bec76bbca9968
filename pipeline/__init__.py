"""koopman-quad domain library: dynamics, trajectories, controllers, observables, regression,
control design, metrics and artifact I/O, as pure functions and small classes.

Nothing in this package knows about Hydra or file-system layout; `stages/` does. The public API
(:data:`__all__`) is importable from here; its names load on first use, so ``import pipeline``
stays fast (torch and python-control are imported when a fit or a design needs them)::

    from pipeline import Flights, KoopmanModel, fit
    model = KoopmanModel.load("artifacts/improved/identify/model.npz")
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    "KoopmanModel": "pipeline.model",
    "LinearModel": "pipeline.model",
    "ModelController": "pipeline.model",
    "fit": "pipeline.model",
    "fit_snapshots": "pipeline.model",
    "methods": "pipeline.model",
    "Flights": "pipeline.evaluation",
    "Lifting": "pipeline.observables",
    "ObservableFamily": "pipeline.observables",
    "OBSERVABLE_FAMILIES": "pipeline.observables",
    "IDENTIFICATION_METHODS": "pipeline.regression",
    "FitParams": "pipeline.regression",
    "TRAJECTORY_FAMILIES": "pipeline.trajectories",
    "Reference": "pipeline.trajectories",
    "CONTROLLER_TYPES": "pipeline.controller_registry",
    "Controller": "pipeline.controller_registry",
    "QuadrotorParams": "pipeline.dynamics",
    "Registry": "pipeline.registry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
