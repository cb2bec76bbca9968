"""The vehicle of a set of flights, read from one place: the ``params`` record of its trajectories.

``simulate`` records the vehicle it flew; ``ingest`` records what is known of the vehicle that
flew a log (every parameter may be ``null``, unknown) and the hover input it estimated. Stages
downstream take the vehicle from there, never from the ``vehicle`` config (which only tells
``simulate`` what to fly), so a model identified on one vehicle is never designed for another.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError, DataError

#: The parameters of :class:`~pipeline.dynamics.QuadrotorParams`, as the record names them.
VEHICLE_FIELDS: tuple[str, ...] = ("mass", "inertia", "arm_length", "c_tau", "gravity", "motor_thrust_min",
                                   "motor_thrust_max")


def unknown_fields(record: Mapping[str, Any]) -> list[str]:
    """The vehicle parameters ``record`` leaves unknown (``motor_thrust_max`` may be: m g / 2)."""
    return [k for k in VEHICLE_FIELDS if k != "motor_thrust_max" and record.get(k) is None]


def vehicle_from_record(record: Mapping[str, Any], source: str, need: str = "") -> QuadrotorParams:
    """The vehicle of a trajectories ``params`` record, validated.

    Parameters
    ----------
    record
        The record (``simulate/trajectories.npz`` key ``params``, parsed).
    source
        The file, named in errors.
    need
        What needs the whole vehicle (named in the error when a parameter is unknown).

    Raises
    ------
    DataError
        A parameter is unknown (an ingested flight: ``ingest.vehicle.<key>`` sets it) or invalid.
    """
    missing = unknown_fields(record)
    if missing:
        raise DataError(f"{source}: vehicle {missing[0]} unknown (flights ingested without it; set "
                        f"ingest.vehicle.{missing[0]}){f', needed by {need}' if need else ''}")
    try:
        params = QuadrotorParams(**{k: record.get(k) for k in VEHICLE_FIELDS})
        params.validate()
    except (ConfigError, TypeError) as err:
        raise DataError(f"{source}: vehicle record is invalid: {err}") from None
    return params
