"""How much memory a stage will need, estimated from the sizes its config asks for.

The estimates are upper-end linear models of what each stage holds at its peak: the arrays it
builds and the MCAP messages it buffers before writing (about 3.6 kB per flight and step in
``simulate``, measured with ``ru_maxrss`` on 4 flights at 5 s and 40 s; the numbers below round
up). They exist to refuse a config such as ``simulate.dt=1e-9`` (3e10 steps per flight) in one
line before anything is allocated, not to predict usage to the megabyte.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pipeline.errors import PipelineError

#: Bytes per flight and time step while ``simulate`` runs (arrays, flight MCAP messages).
SIMULATE_BYTES_PER_STEP = 4096
#: Bytes per flight and time step in memory once the flights are loaded (40 float64 channels).
TRAJECTORY_BYTES_PER_STEP = 40 * 8
_F64 = 8
_STATE = 13
_INPUTS = 4
#: Bytes per message buffered for an MCAP (JSON text and its Python objects).
MCAP_BYTES_PER_STEP = 1536


@dataclass(frozen=True)
class Estimate:
    """Estimated peak memory of one stage: ``bytes``, how it was reached (``why``) and the
    config keys that drive it (``keys``)."""

    bytes: float
    why: str
    keys: tuple[str, ...]


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units (``"9.6 TiB"``)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n / 1024:.3g} PiB"


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _flights(sim: Mapping[str, Any]) -> tuple[float, float] | None:
    """(flights, steps per flight) of a simulate section, ``None`` if its values are invalid
    (the stage's own checks report those)."""
    k = _number(sim.get("n_trajectories"))
    k_test = _number(sim.get("n_test_trajectories"))
    duration, dt = _number(sim.get("duration")), _number(sim.get("dt"))
    if None in (k, k_test, duration, dt) or dt <= 0 or duration <= 0 or k < 0 or k_test < 0:
        return None
    return k + k_test, duration / dt


_SIM_KEYS = ("simulate.n_trajectories", "simulate.n_test_trajectories", "simulate.duration",
             "simulate.dt")


def _lifted_dim(config: Mapping[str, Any]) -> int | None:
    from pipeline.observables import Lifting  # the lifting knows its dimension before fitting

    lift = config["lift"]
    try:
        return Lifting.from_config(lift["observables"], dedup=lift["dedup"], seed=0).dim
    except (PipelineError, TypeError, KeyError, ValueError):
        return None  # lift's configure reports it


def estimate(stage: str, config: Mapping[str, Any]) -> Estimate | None:
    """The estimated peak memory of ``stage`` under ``config`` (the whole config as plain
    containers), ``None`` if the sizes are invalid (each stage's own checks then report them)
    or the stage is not known here."""
    sim = config["simulate"]
    sizes = _flights(sim)
    if sizes is None:
        return None
    k, n = sizes
    steps = k * (n + 1)
    flights = f"{k:.0f} flights x {n:.3g} steps"
    if stage == "simulate":
        return Estimate(steps * SIMULATE_BYTES_PER_STEP, flights, _SIM_KEYS)
    p = _lifted_dim(config)
    if p is None:
        return None
    loaded = steps * TRAJECTORY_BYTES_PER_STEP
    lifted = steps * (_F64 * (2 * p + _INPUTS) + 3 * _F64)
    keys = _SIM_KEYS + ("lift.observables",)
    why = f"{flights}, p = {p}"
    if stage == "lift":
        # The trajectories, every lifted state and the two snapshot matrices, with temporaries.
        return Estimate(loaded + 2 * steps * _F64 * p + 2 * lifted, why, keys)
    if stage == "identify":
        return Estimate(2 * lifted, why, keys)
    if stage == "evaluate":
        ev = config["evaluate"]
        try:
            windows = float(ev["n_windows"])
            horizons = float(sum(ev["horizons"])) + float(ev["max_horizon"])
            hover = float(ev["hover_recovery"]["n_trials"]) * float(ev["hover_recovery"]["duration"])
            closed = float(len(ev["controllers"]) + 1) * float(sim["n_test_trajectories"]) * float(
                ev["closed_loop_duration"])
        except (TypeError, KeyError, ValueError):
            return None
        dt = float(sim["dt"])
        predicted = windows * horizons * (_STATE * _F64 * 4 + p * _F64 * 2)
        flown = (hover + closed) / dt * (_STATE * _F64 * 3 + MCAP_BYTES_PER_STEP)
        return Estimate(loaded + lifted + predicted + flown, why + ", evaluate windows and flights",
                        keys + ("evaluate.n_windows", "evaluate.horizons", "evaluate.max_horizon",
                                "evaluate.hover_recovery.n_trials"))
    return None
