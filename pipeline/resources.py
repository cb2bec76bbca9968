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
    return f"{n:.3g} PiB"  # the loop has already divided by 1024**5


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _split_flights(sim: Mapping[str, Any], split: str) -> tuple[int, tuple[str, ...]] | None:
    """(flights, the keys that set their number) of the ``split`` mixture of a simulate section:
    families x yaw modes, ``counts[family]`` (else ``n_per_case``) flights each. ``None`` if
    the mixture is invalid (the stage's own checks report it)."""
    from pipeline.trajectories import flight_cases  # the simulate stage counts its flights the same way

    spec = sim.get(split)
    if not isinstance(spec, Mapping) or not isinstance(sim.get("families"), Mapping):
        return None
    try:
        cases = flight_cases(sim["families"], spec["families"], spec["yaw_modes"], spec["n_per_case"],
                             spec.get("counts"))
    except (PipelineError, TypeError, KeyError, AttributeError, ValueError):
        return None
    counts = dict(spec.get("counts") or {})
    keys = ((f"simulate.{split}.n_per_case",) if any(c.name not in counts for c in cases) else ()) + (
        (f"simulate.{split}.counts",) if counts else ())
    return sum(c.n for c in cases), keys


def _flights(
    sim: Mapping[str, Any],
) -> tuple[dict[str, int], float, dict[str, tuple[str, ...]], tuple[str, ...]] | None:
    """(flights per split, steps per flight, the keys that set each split's flights, the keys of
    the steps) of a simulate section, ``None`` if its values are invalid (the stage's own checks
    report those)."""
    duration, dt = _number(sim.get("duration")), _number(sim.get("dt"))
    if None in (duration, dt) or dt <= 0 or duration <= 0:
        return None
    counts, keys = {}, {}
    for split in ("train", "test"):
        flights = _split_flights(sim, split)
        if flights is None:
            return None
        counts[split], keys[split] = flights
    return counts, duration / dt, keys, ("simulate.duration", "simulate.dt")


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
    per_split, n, split_keys, step_keys = sizes
    sim_keys = split_keys["train"] + split_keys["test"] + step_keys
    k = sum(per_split.values())
    steps = k * (n + 1)
    flights = f"{k} flights x {n:.3g} steps"
    if stage == "simulate":
        return Estimate(steps * SIMULATE_BYTES_PER_STEP, flights, sim_keys)
    p = _lifted_dim(config)
    if p is None:
        return None
    loaded = steps * TRAJECTORY_BYTES_PER_STEP
    snapshot_bytes = _F64 * (2 * p + _INPUTS) + 3 * _F64
    lifted = steps * snapshot_bytes
    # lift lifts only the training flights, and identify reads only those.
    train_steps = per_split["train"] * (n + 1)
    lifted_train = train_steps * snapshot_bytes
    keys = sim_keys + ("lift.observables",)
    train_keys = split_keys["train"] + step_keys + ("lift.observables",)
    train_why = f"{per_split['train']} training flights x {n:.3g} steps, p = {p}"
    if stage == "lift":
        # The trajectories, the training flights' lifted states and their two snapshot matrices,
        # with temporaries.
        return Estimate(loaded + 2 * train_steps * _F64 * p + 2 * lifted_train,
                        f"{flights} loaded, {train_why}", keys)
    if stage == "identify":
        return Estimate(2 * lifted_train, train_why, train_keys)
    why = f"{flights}, p = {p}"
    if stage == "evaluate":
        ev = config["evaluate"]
        try:
            scored = float(per_split[ev["split"]])
            # windows_per_flight windows per scored flight at each horizon, one per flight on the curve.
            window_steps = scored * (float(ev["windows_per_flight"]) * float(sum(ev["horizons"]))
                                     + float(ev["max_horizon"]))
            hover = float(ev["hover_recovery"]["n_trials"]) * float(ev["hover_recovery"]["duration"])
            # Every controller's flights are kept (with the reference) until the tables are written.
            n_controllers = len(config["controller"])
            closed = float(n_controllers + 1) * scored * float(ev["closed_loop_duration"])
        except (TypeError, KeyError, ValueError):
            return None
        dt = float(sim["dt"])
        predicted = window_steps * (_STATE * _F64 * 4 + p * _F64 * 2)
        flown = (hover + closed) / dt * (_STATE * _F64 * 3 + MCAP_BYTES_PER_STEP)
        return Estimate(loaded + lifted + predicted + flown,
                        why + f", evaluate windows and the flights of {n_controllers} "
                        f"controller{'s' if n_controllers != 1 else ''}",
                        keys + ("evaluate.windows_per_flight", "evaluate.horizons", "evaluate.max_horizon",
                                "evaluate.closed_loop_duration", "controller",
                                "evaluate.hover_recovery.n_trials"))
    return None
