"""What the MCAP files carry: flights as Foxglove-ready channels and pre-encoded messages.

One message per flight and step holds everything a Plot panel compares (the state, its Euler
angles, and optionally the reference and the motor thrusts, as flat named numbers), and one
``/tf`` message per step (``foxglove.FrameTransforms``) places every body frame in ``world`` for
the 3D panel; each reference path is one ``foxglove.PosesInFrame`` message. That is ``K + 1`` messages per step instead of six per flight
and step, which made encoding the dominant cost of writing.

Messages are encoded here, with per-layout templates, into exactly the bytes
:func:`pipeline.provenance.canonical_json` gives for the same object (sorted keys, no spaces,
``repr`` floats), a few times faster than encoding dicts. :func:`pipeline.artifacts.write_mcap`
takes them as they are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.artifacts import (
    McapChannel,
    frame_transform_schema,
    number_fields_schema,
    pose_in_frame_schema,
    seconds_to_ns,
)
from pipeline.errors import DataError
from pipeline.provenance import canonical_json
from pipeline.rotation import quat_to_euler
from pipeline.state import INPUT_NAMES, STATE_NAMES

FRAME_TRANSFORMS_SCHEMA_NAME = "foxglove.FrameTransforms"
POSES_IN_FRAME_SCHEMA_NAME = "foxglove.PosesInFrame"
STATE_SCHEMA_NAME = "koopman_quad.State"
#: Fields of a state message besides ``STATE_NAMES``: the ZYX Euler angles (rad).
EULER_NAMES: tuple[str, ...] = ("roll", "pitch", "yaw")
#: Prefix of the reference's fields in a state message (``ref_p_x``, ``ref_roll``, ...).
REFERENCE_PREFIX = "ref_"
#: At most this many poses in a reference-path message (a line in the 3D panel needs no more).
MAX_PATH_POSES = 1000
_NS_PER_S = 1_000_000_000

Message = tuple[str, int, bytes]


@dataclass(frozen=True)
class Recording:
    """Channels and ``(topic, log_time_ns, encoded message)`` tuples of one MCAP file."""

    channels: list[McapChannel]
    messages: list[Message]

    def __add__(self, other: Recording) -> Recording:
        return Recording(self.channels + other.channels, self.messages + other.messages)


def _template(fields: Sequence[str]) -> tuple[str, list[int]]:
    """A ``%r`` template of a flat object with ``fields`` in sorted order, and that order."""
    order = sorted(range(len(fields)), key=lambda i: fields[i])
    return "{" + ",".join(f'"{fields[i]}":%r' for i in order) + "}", order


def _check_finite(what: str, values: NDArray[np.float64]) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise DataError(f"{what}: non-finite value at index {index}; MCAP (JSON) cannot hold it")


def state_fields(reference: bool, thrust: bool) -> tuple[str, ...]:
    """Field names of a state message (the reference's prefixed with ``ref_``)."""
    names = STATE_NAMES + EULER_NAMES
    return (names + (tuple(REFERENCE_PREFIX + n for n in names) if reference else ())
            + (INPUT_NAMES if thrust else ()))


def states(
    topic: str,
    t_ns: NDArray[np.int64],
    x: NDArray[np.float64],
    reference: NDArray[np.float64] | None = None,
    thrust: NDArray[np.float64] | None = None,
    metadata: Mapping[str, str] | None = None,
) -> Recording:
    """One state message per step on ``topic``.

    Parameters
    ----------
    t_ns
        (T,) log times, ns.
    x
        (T', 13) states, T' <= T (a flight that diverged stops early); Euler angles are added.
    reference
        Optional (>= T', 13) reference states, written beside as ``ref_*``.
    thrust
        Optional (N, 4) motor thrusts (N); step k carries ``thrust[k]`` while k < N (a flight's
        last state has no thrust after it).
    """
    x = np.asarray(x, dtype=np.float64)
    steps = len(x)
    columns = [x, quat_to_euler(x[:, 6:10])]
    if reference is not None:
        ref = np.asarray(reference, dtype=np.float64)[:steps]
        columns += [ref, quat_to_euler(ref[:, 6:10])]
    values = np.hstack(columns)
    _check_finite(topic, values)
    full, full_order = _template(state_fields(reference is not None, thrust is not None))
    bare, bare_order = _template(state_fields(reference is not None, False))
    n_thrust = 0
    if thrust is not None:
        thrust = np.asarray(thrust, dtype=np.float64)[:steps]
        _check_finite(f"{topic} thrust", thrust)
        n_thrust = len(thrust)
        values_u = np.hstack([values[:n_thrust], thrust])
    messages = []
    times = t_ns[:steps].tolist()
    if n_thrust:
        rows = values_u[:, full_order].tolist()
        messages += [(topic, t, (full % tuple(row)).encode()) for t, row in zip(times, rows)]
    rows = values[n_thrust:, bare_order].tolist()
    messages += [(topic, t, (bare % tuple(row)).encode()) for t, row in zip(times[n_thrust:], rows)]
    schema = number_fields_schema("state", state_fields(reference is not None, thrust is not None))
    # The thrusts are absent from a flight's last message, so only the rest is required.
    schema["required"] = list(state_fields(reference is not None, False))
    return Recording([McapChannel(topic, STATE_SCHEMA_NAME, schema, dict(metadata or {}))], messages)


def _frame_template(child: str, parent: str) -> str:
    # Keys sorted as canonical JSON sorts them; %r takes w x y z, nsec sec, then x y z.
    return ('{"child_frame_id":%s,"parent_frame_id":%s,' % (canonical_json(child), canonical_json(parent))
            + '"rotation":{"w":%r,"x":%r,"y":%r,"z":%r},"timestamp":{"nsec":%d,"sec":%d},'
            '"translation":{"x":%r,"y":%r,"z":%r}}')


def frame_transforms(
    frames: Mapping[str, tuple[NDArray[np.int64], NDArray[np.float64]]], parent: str = "world",
    topic: str = "/tf",
) -> Recording:
    """``foxglove.FrameTransforms`` on ``topic``: at each log time, every frame that has a pose then.

    Parameters
    ----------
    frames
        Child frame id -> ``(t_ns (T,), x (T', 13))`` with T' <= T: the position and scalar-first
        quaternion of each state place the frame in ``parent`` at that time (a frame whose flight
        diverged is published for its first T' steps).
    """
    parts: dict[int, list[str]] = {}
    for child, (t_ns, x) in frames.items():
        x = np.asarray(x, dtype=np.float64)
        _check_finite(f"{topic} {child}", x[:, 0:10])
        times = np.asarray(t_ns, dtype=np.int64)[: len(x)]
        sec, nsec = np.divmod(times, _NS_PER_S)
        quat = x[:, 6:10] / np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
        template = _frame_template(child, parent)
        for t, q, ns, s, pos in zip(times.tolist(), quat.tolist(), nsec.tolist(), sec.tolist(),
                                    x[:, 0:3].tolist()):
            parts.setdefault(t, []).append(template % (*q, ns, s, *pos))
    messages = [(topic, t, ('{"transforms":[' + ",".join(parts[t]) + "]}").encode()) for t in sorted(parts)]
    schema = {"title": FRAME_TRANSFORMS_SCHEMA_NAME, "type": "object",
              "properties": {"transforms": {"type": "array", "items": frame_transform_schema()}},
              "required": ["transforms"]}
    return Recording([McapChannel(topic, FRAME_TRANSFORMS_SCHEMA_NAME, schema)], messages)


def path(topic: str, t_ns: int, x: NDArray[np.float64], frame_id: str = "world") -> Recording:
    """A reference path as one ``foxglove.PosesInFrame`` message at ``t_ns``.

    ``x`` (T, 13) states; at most :data:`MAX_PATH_POSES` of them, evenly spaced, first and last
    included.
    """
    x = np.asarray(x, dtype=np.float64)
    _check_finite(topic, x[:, 0:10])
    keep = np.unique(np.linspace(0, len(x) - 1, min(len(x), MAX_PATH_POSES)).round().astype(int))
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    poses = [{"position": dict(zip("xyz", row[0:3])),
              "orientation": {"x": row[7], "y": row[8], "z": row[9], "w": row[6]}}
             for row in x[keep].tolist()]
    message = {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": frame_id, "poses": poses}
    pose_schema = pose_in_frame_schema()["properties"]["pose"]
    schema = {"title": POSES_IN_FRAME_SCHEMA_NAME, "type": "object",
              "properties": {"timestamp": pose_in_frame_schema()["properties"]["timestamp"],
                             "frame_id": {"type": "string"},
                             "poses": {"type": "array", "items": pose_schema}},
              "required": ["timestamp", "frame_id", "poses"]}
    return Recording([McapChannel(topic, POSES_IN_FRAME_SCHEMA_NAME, schema)],
                     [(topic, int(t_ns), canonical_json(message).encode())])


def flights(t: NDArray[np.float64], x: NDArray[np.float64], x_ref: NDArray[np.float64],
            u: NDArray[np.float64], labels: Sequence[str]) -> Recording:
    """The simulate stage's recording: per flight ``/flight/<label>/state`` (state, reference,
    thrusts) and ``/flight/<label>/reference_path``; ``/tf`` with the frames ``<label>/body``
    (the reference is a path, not a frame: float-to-text conversion is what writing costs).

    ``t`` (N+1,) s; ``x``, ``x_ref`` (K, N+1, 13); ``u`` (K, N, 4) N.
    """
    t_ns = np.atleast_1d(seconds_to_ns(t))
    frames = {}
    rec = Recording([], [])
    for i, label in enumerate(labels):
        frames[f"{label}/body"] = (t_ns, x[i])
        rec += states(f"/flight/{label}/state", t_ns, x[i], x_ref[i], u[i])
        rec += path(f"/flight/{label}/reference_path", int(t_ns[0]), x_ref[i])
    return frame_transforms(frames) + rec


def prediction_windows(t: NDArray[np.float64], x_true: NDArray[np.float64], x_pred: NDArray[np.float64],
                       start: NDArray[np.int64], flight_labels: Sequence[str]) -> Recording:
    """The evaluate stage's open-loop predictions: per window ``w`` ``/window/<w>/true`` and
    ``/window/<w>/predicted`` (states from step ``start[w] + 1`` on, with the window's flight and
    start step as channel metadata) and ``/tf`` frames ``window/<w>/true``, ``window/<w>/predicted``.

    ``t`` (N+1,) s of the flights; ``x_true``, ``x_pred`` (W, H, 13); ``flight_labels`` (W,).
    """
    t_ns = np.atleast_1d(seconds_to_ns(t))
    horizon = x_pred.shape[1]
    frames = {}
    rec = Recording([], [])
    for w in range(x_pred.shape[0]):
        times = t_ns[start[w] + 1: start[w] + 1 + horizon]
        meta = {"flight": str(flight_labels[w]), "start_step": str(int(start[w]))}
        for kind, xs in (("true", x_true[w]), ("predicted", x_pred[w])):
            rec += states(f"/window/{w}/{kind}", times, xs, metadata=meta)
            frames[f"window/{w}/{kind}"] = (times, xs)
    return frame_transforms(frames) + rec


def closed_loop(t: NDArray[np.float64], x_ref: NDArray[np.float64], labels: Sequence[str],
                flown: Mapping[str, Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]]],
                notes: Mapping[str, Sequence[str]]) -> Recording:
    """The evaluate stage's closed-loop flights: per flight and controller
    ``/closed_loop/<label>/<controller>/state`` (state and motor thrusts; a diverged flight up to
    its divergence, the message in the channel's ``diverged`` metadata), the reference as
    ``/closed_loop/<label>/reference/state`` and ``.../reference_path``; ``/tf`` frames
    ``<label>/<controller>``.

    ``t`` (N+1,) s; ``x_ref`` (K, N+1, 13); ``flown[controller][k]`` = ``(x (T', 13), u (T'-1, 4))``.
    """
    t_ns = np.atleast_1d(seconds_to_ns(t))
    frames = {}
    rec = Recording([], [])
    for i, label in enumerate(labels):
        rec += states(f"/closed_loop/{label}/reference/state", t_ns, x_ref[i])
        rec += path(f"/closed_loop/{label}/reference_path", int(t_ns[0]), x_ref[i])
        for name, per_flight in flown.items():
            xs, us = per_flight[i]
            meta = {"diverged": notes[name][i]} if notes[name][i] else {}
            rec += states(f"/closed_loop/{label}/{name}/state", t_ns, xs, thrust=us, metadata=meta)
            frames[f"{label}/{name}"] = (t_ns, xs)
    return frame_transforms(frames) + rec
