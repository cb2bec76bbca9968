"""PX4 ULog files (parsed with ``pyulog``): the topics of a flight, in PX4's conventions.

Topics are mapped in ``ingest.ulog``: ``odometry`` (vehicle_odometry: ``position[3]``,
``velocity[3]``, ``q[4]``, ``angular_velocity[3]``), or ``local_position`` (vehicle_local_position:
``x, y, z, vx, vy, vz``) with ``attitude`` (vehicle_attitude: ``q[4]``) and ``angular_velocity``
(vehicle_angular_velocity: ``xyz[3]``); ``input`` (actuator_motors: ``control[0..3]``). PX4 logs
NED / FRD, scalar-first quaternions, microsecond timestamps (``conf/ingest/ulog.yaml`` declares
them). Each topic's ``timestamp_sample`` is used where it is logged (when the sample was taken),
else its ``timestamp``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from pyulog import ULog

from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.ingest import Streams, stream

#: Fields read from each topic role, per stream.
_FIELDS: dict[str, dict[str, list[str]]] = {
    "odometry": {"position": [f"position[{i}]" for i in range(3)], "velocity": [f"velocity[{i}]" for i in range(3)],
                 "attitude": [f"q[{i}]" for i in range(4)],
                 "angular_velocity": [f"angular_velocity[{i}]" for i in range(3)]},
    "local_position": {"position": ["x", "y", "z"], "velocity": ["vx", "vy", "vz"]},
    "attitude": {"attitude": [f"q[{i}]" for i in range(4)]},
    "angular_velocity": {"angular_velocity": [f"xyz[{i}]" for i in range(3)]},
    "input": {"input": [f"control[{i}]" for i in range(4)]},
}


def read(path: str, cfg: Mapping[str, Any]) -> Streams:
    """The flight streams of the ULog ``path`` (topics from ``cfg["ulog"]``), times in the log's
    unit (us; ``conventions.time_scale`` converts).

    Raises
    ------
    ArtifactError
        The file is missing or not a ULog.
    DataError
        A mapped topic or one of its fields is not in the log (naming it).
    """
    topics = cfg["ulog"]
    roles = ["odometry"] if topics["odometry"] else ["local_position", "attitude", "angular_velocity"]
    roles.append("input")
    for role in roles:
        if not topics[role]:
            raise ConfigError(f"ulog.{role}", "must name a topic (or set ulog.odometry)")
    try:
        log = ULog(path, [topics[r] for r in roles])
    except FileNotFoundError:
        raise ArtifactError(path, "missing") from None
    except Exception as exc:  # noqa: BLE001 - pyulog raises bare exceptions on a corrupt file
        raise ArtifactError(path, f"not a readable ULog: {' '.join(str(exc).split())}") from None
    present = sorted({d.name for d in log.data_list})
    signals = {}
    for role in roles:
        name = topics[role]
        try:
            data = log.get_dataset(name).data
        except (KeyError, IndexError, ValueError):
            raise DataError(f"{path}: no topic {name} (ingest.ulog.{role}); the log has: "
                            f"{', '.join(present) or 'no topics'}") from None
        t = data.get("timestamp_sample", data["timestamp"])
        for kind, fields in _FIELDS[role].items():
            missing = [f for f in fields if f not in data]
            if missing:
                raise DataError(f"{path}: topic {name} (ingest.ulog.{role}) has no field {missing[0]!r}")
            signals[kind] = stream(t, np.stack([data[f] for f in fields], axis=1), kind, f"{path} ({name})")
    return Streams(signals)
