"""What the MCAP files carry: flights as Foxglove-ready protobuf channels.

Every message is protobuf. A flight's states go on one channel of ``koopman_quad.State`` (flat
named numbers a Plot panel reads: position, velocity, ZYX Euler angles, body rates, and optionally
the reference's and the motor thrusts); ``/tf`` (``foxglove.FrameTransforms``) places every body
frame in ``world`` at each recorded step; one ``foxglove.SceneUpdate`` on ``/scene`` draws each
vehicle as a marker locked to its frame and each reference path as a line, so the 3D panel shows
the flights with nothing to configure.

The MCAP files are for looking at flights; the ``.npz`` artifacts hold the numbers. So the states
are ``float`` (32-bit: 7 significant digits, 0.1 um on a 1 m path) and recorded every
``every``-th step; ``/tf`` keeps Foxglove's doubles. The flights' bytes are then a sixth of
full-rate double-precision JSON (docs/decisions/2026-12-18-protobuf-mcap.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.timestamp_pb2 import Timestamp
from numpy.typing import NDArray

from pipeline.artifacts import McapChannel, seconds_to_ns
from pipeline.rotation import quat_to_euler
from pipeline.state import INPUT_NAMES, STATE_NAMES

#: Fields of a state message, in field-number order: the state with Euler angles (rad) in place
#: of the quaternion (the quaternion is in ``/tf``), the reference's prefixed with ``ref_``, then
#: the motor thrusts (N).
PLOT_NAMES: tuple[str, ...] = STATE_NAMES[0:6] + ("roll", "pitch", "yaw") + STATE_NAMES[10:13]
REFERENCE_PREFIX = "ref_"
STATE_FIELDS: tuple[str, ...] = PLOT_NAMES + tuple(REFERENCE_PREFIX + n for n in PLOT_NAMES) + INPUT_NAMES
STATE_SCHEMA_NAME = "koopman_quad.State"
SCENE_TOPIC = "/scene"
TF_TOPIC = "/tf"
#: At most this many points in a reference path's line (the 3D panel needs no more).
MAX_PATH_POINTS = 300
#: Drawn arm length of the vehicle marker (m): the paper's vehicle (l = 0.086 m) would be a dot
#: beside paths metres long.
MARKER_ARM = 0.25
#: Marker colours (r, g, b) by role: the reference red as in the figures, predictions grey.
COLORS = {"reference": (0.84, 0.15, 0.16), "flown": (0.12, 0.47, 0.71), "predicted": (0.5, 0.5, 0.5)}
_NS_PER_S = 1_000_000_000

Message = tuple[str, int, bytes]


def numbers_message(full_name: str, fields: Sequence[str]) -> type:
    """A protobuf message class ``full_name`` (``package.Name``) of optional ``float`` fields
    ``fields``, numbered from 1 in that order: proto2, so a field that is not set (a flight's last
    thrust, the reference where there is none) is absent rather than 0."""
    package, name = full_name.rsplit(".", 1)
    proto = descriptor_pb2.FileDescriptorProto(name=f"{package}/{name}.proto", package=package, syntax="proto2")
    message = proto.message_type.add(name=name)
    for number, field in enumerate(fields, start=1):
        message.field.add(name=field, number=number, type=descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT,
                          label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


#: ``koopman_quad.State``: a flight's state, reference and thrusts (:data:`STATE_FIELDS`).
State = numbers_message(STATE_SCHEMA_NAME, STATE_FIELDS)


@dataclass(frozen=True)
class Recording:
    """Channels and ``(topic, log_time_ns, encoded message)`` tuples of one MCAP file."""

    channels: list[McapChannel]
    messages: list[Message]

    def __add__(self, other: Recording) -> Recording:
        return Recording(self.channels + other.channels, self.messages + other.messages)


def plot_values(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """(T, 13) states -> (T, 12) values of :data:`PLOT_NAMES` (Euler angles from the quaternion)."""
    x = np.asarray(x, dtype=np.float64)
    return np.hstack([x[:, 0:6], quat_to_euler(x[:, 6:10]), x[:, 10:13]])


def _encode_rows(fields: Sequence[str], values: NDArray[np.float64]) -> list[bytes]:
    """Each row of ``values`` (T, len(fields)) as a serialized ``State`` with those fields set.

    Hand-encoded (tag, little-endian float32 per field, in field-number order): the bytes the
    protobuf library writes for the same message (the test checks), an order of magnitude faster
    for the tens of thousands of messages of a file.
    """
    numbers = [STATE_FIELDS.index(name) + 1 for name in fields]
    if numbers != sorted(numbers):
        raise ValueError("fields must be in STATE_FIELDS order")
    layout = []
    for i, number in enumerate(numbers):
        tag = (number << 3) | 5  # wire type 5: 32-bit
        layout += [(f"t{i}", "u1")] if tag < 128 else [(f"t{i}", "u1"), (f"s{i}", "u1")]
        layout.append((f"v{i}", "<f4"))
    rows = np.zeros(len(values), dtype=np.dtype(layout))
    for i, number in enumerate(numbers):
        tag = (number << 3) | 5
        if tag < 128:
            rows[f"t{i}"] = tag
        else:
            rows[f"t{i}"], rows[f"s{i}"] = (tag & 0x7F) | 0x80, tag >> 7
        rows[f"v{i}"] = values[:, i]
    raw, size = rows.tobytes(), rows.dtype.itemsize
    return [raw[k * size:(k + 1) * size] for k in range(len(values))]


def states(
    topic: str,
    t_ns: NDArray[np.int64],
    x: NDArray[np.float64],
    reference: NDArray[np.float64] | None = None,
    thrust: NDArray[np.float64] | None = None,
    metadata: Mapping[str, str] | None = None,
    every: int = 1,
) -> Recording:
    """One ``koopman_quad.State`` per recorded step on ``topic``.

    Parameters
    ----------
    t_ns
        (T,) log times, ns.
    x
        (T', 13) states, T' <= T (a flight that diverged stops early).
    reference
        Optional (>= T', 13) reference states, written beside as ``ref_*``.
    thrust
        Optional (N, 4) motor thrusts (N); step k carries ``thrust[k]`` while k < N (a flight's
        last state has no thrust after it).
    every
        Record steps 0, every, 2 every, ... and the last one (where a flight ends or diverged).
    """
    steps = len(x)
    values = plot_values(x)
    fields = PLOT_NAMES
    if reference is not None:
        values = np.hstack([values, plot_values(np.asarray(reference)[:steps])])
        fields = fields + tuple(REFERENCE_PREFIX + n for n in PLOT_NAMES)
    keep = recorded_steps(steps, every)
    times = np.asarray(t_ns)[keep].tolist()
    if thrust is None:
        data = _encode_rows(fields, values[keep])
    else:
        thrust = np.asarray(thrust, dtype=np.float64)[:steps]
        with_u = keep[keep < len(thrust)]
        data = (_encode_rows(fields + INPUT_NAMES, np.hstack([values[with_u], thrust[with_u]]))
                + _encode_rows(fields, values[keep[len(with_u):]]))
    messages = [(topic, t, d) for t, d in zip(times, data)]
    return Recording([McapChannel(topic, State, dict(metadata or {}))], messages)


def recorded_steps(steps: int, every: int) -> NDArray[np.int64]:
    """Indices 0, every, 2 every, ... of ``steps`` states, and the last one."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if steps == 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.append(np.arange(0, steps, every), steps - 1))


def record_every(period: float, dt: float) -> int:
    """Steps between recorded states for a recording ``period`` (s) of flights with step ``dt``
    (s): the nearest whole number of steps, at least one.

    Raises
    ------
    ValueError
        ``period`` is not a finite number > 0.
    """
    if isinstance(period, bool) or not isinstance(period, (int, float)) or not 0 < period < float("inf"):
        raise ValueError(f"must be a number of seconds > 0, got {period!r}")
    return max(1, round(period / dt))


def _timestamp(t_ns: int) -> Timestamp:
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return Timestamp(seconds=sec, nanos=nsec)


def frame_transforms(
    frames: Mapping[str, tuple[NDArray[np.int64], NDArray[np.float64]]], parent: str = "world",
    every: int = 1,
) -> Recording:
    """``foxglove.FrameTransforms`` on ``/tf``: at each log time, every frame that has a pose then.

    Parameters
    ----------
    frames
        Child frame id -> ``(t_ns (T,), x (T', 13))`` with T' <= T: the position and scalar-first
        quaternion of each state place the frame in ``parent`` at that time (a frame whose flight
        diverged is published for its first T' steps). Steps as :func:`recorded_steps`.
    """
    parts: dict[int, list[FrameTransform]] = {}
    for child, (t_ns, x) in frames.items():
        x = np.asarray(x, dtype=np.float64)
        keep = recorded_steps(len(x), every)
        norm = np.linalg.norm(x[keep, 6:10], axis=1, keepdims=True)
        quat = np.divide(x[keep, 6:10], norm, out=np.full((len(keep), 4), np.nan), where=norm > 0)
        for t, q, p in zip(np.asarray(t_ns)[keep].tolist(), quat.tolist(), x[keep, 0:3].tolist()):
            parts.setdefault(t, []).append(FrameTransform(
                timestamp=_timestamp(t), parent_frame_id=parent, child_frame_id=child,
                translation=Vector3(x=p[0], y=p[1], z=p[2]), rotation=Quaternion(x=q[1], y=q[2], z=q[3], w=q[0])))
    messages = [(TF_TOPIC, t, FrameTransforms(transforms=parts[t]).SerializeToString(deterministic=True))
                for t in sorted(parts)]
    return Recording([McapChannel(TF_TOPIC, FrameTransforms)], messages)


def _color(role: str, alpha: float = 1.0) -> Color:
    r, g, b = COLORS[role]
    return Color(r=r, g=g, b=b, a=alpha)


def vehicle_entity(t_ns: int, entity_id: str, frame_id: str, role: str) -> SceneEntity:
    """A quadrotor marker (two crossed arms and a hub, :data:`MARKER_ARM`) locked to ``frame_id``:
    it moves as ``/tf`` moves the frame."""
    # Arms along the body's x +- y diagonals: the motors of the X layout sit at 45 degrees.
    arms = [CubePrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(z=np.sin(a / 2), w=np.cos(a / 2))),
                          size=Vector3(x=2.0 * MARKER_ARM, y=0.03, z=0.02), color=_color(role))
            for a in (np.pi / 4, -np.pi / 4)]
    hub = CubePrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                        size=Vector3(x=0.08, y=0.08, z=0.05), color=_color(role))
    return SceneEntity(timestamp=_timestamp(t_ns), frame_id=frame_id, id=entity_id, frame_locked=True,
                       cubes=arms + [hub])


def path_entity(t_ns: int, entity_id: str, x: NDArray[np.float64], role: str, frame_id: str = "world") -> SceneEntity:
    """A path through the positions of ``x`` (T, 13) as a line in ``frame_id``: at most
    :data:`MAX_PATH_POINTS` of them, evenly spaced, first and last included."""
    x = np.asarray(x, dtype=np.float64)
    keep = np.unique(np.linspace(0, len(x) - 1, min(len(x), MAX_PATH_POINTS)).round().astype(int))
    points = [Point3(x=p[0], y=p[1], z=p[2]) for p in x[keep, 0:3].tolist()]
    line = LinePrimitive(type=LinePrimitive.LINE_STRIP, pose=Pose(orientation=Quaternion(w=1.0)), thickness=0.02,
                         points=points, color=_color(role, 0.8))
    return SceneEntity(timestamp=_timestamp(t_ns), frame_id=frame_id, id=entity_id, lines=[line])


def scene(t_ns: int, entities: Sequence[SceneEntity]) -> Recording:
    """One ``foxglove.SceneUpdate`` on ``/scene`` at ``t_ns`` with ``entities`` (no lifetime:
    they stay for the whole file)."""
    message = SceneUpdate(entities=list(entities)).SerializeToString(deterministic=True)
    return Recording([McapChannel(SCENE_TOPIC, SceneUpdate)], [(SCENE_TOPIC, int(t_ns), message)])


def flights(t: NDArray[np.float64], x: NDArray[np.float64], x_ref: NDArray[np.float64],
            u: NDArray[np.float64], labels: Sequence[str], every: int = 1) -> Recording:
    """The simulate stage's recording: per flight ``/flight/<label>/state`` (state, reference,
    thrusts); ``/tf`` with the frames ``<label>/body``; ``/scene`` with each vehicle on its frame
    and each reference path.

    ``t`` (N+1,) s; ``x``, ``x_ref`` (K, N+1, 13); ``u`` (K, N, 4) N; ``every`` as in :func:`states`.
    """
    t_ns = np.atleast_1d(seconds_to_ns(t))
    frames, entities = {}, []
    rec = Recording([], [])
    for i, label in enumerate(labels):
        frames[f"{label}/body"] = (t_ns, x[i])
        rec += states(f"/flight/{label}/state", t_ns, x[i], x_ref[i], u[i], every=every)
        entities += [vehicle_entity(int(t_ns[0]), f"{label}/vehicle", f"{label}/body", "flown"),
                     path_entity(int(t_ns[0]), f"{label}/reference", x_ref[i], "reference")]
    return frame_transforms(frames, every=every) + scene(int(t_ns[0]), entities) + rec


def prediction_windows(t: NDArray[np.float64], x_true: NDArray[np.float64], x_pred: NDArray[np.float64],
                       start: NDArray[np.int64], flight_labels: Sequence[str], every: int = 1) -> Recording:
    """The evaluate stage's open-loop predictions: per window ``w`` ``/window/<w>/true`` and
    ``/window/<w>/predicted`` (from step ``start[w] + 1`` on, with the window's flight and start
    step as channel metadata); ``/tf`` frames ``window/<w>/true``, ``window/<w>/predicted``;
    ``/scene`` with a marker on each and the true path.

    ``t`` (N+1,) s of the flights; ``x_true``, ``x_pred`` (W, H, 13); ``flight_labels`` (W,);
    ``every`` as in :func:`states`.
    """
    t_ns = np.atleast_1d(seconds_to_ns(t))
    horizon = x_pred.shape[1]
    frames, entities = {}, []
    rec = Recording([], [])
    for w in range(x_pred.shape[0]):
        times = t_ns[start[w] + 1: start[w] + 1 + horizon]
        meta = {"flight": str(flight_labels[w]), "start_step": str(int(start[w]))}
        for kind, xs in (("true", x_true[w]), ("predicted", x_pred[w])):
            rec += states(f"/window/{w}/{kind}", times, xs, metadata=meta, every=every)
            frames[f"window/{w}/{kind}"] = (times, xs)
            entities.append(vehicle_entity(int(times[0]), f"window/{w}/{kind}", f"window/{w}/{kind}",
                                           "predicted" if kind == "predicted" else "flown"))
        entities.append(path_entity(int(times[0]), f"window/{w}/true_path", x_true[w], "reference"))
    return frame_transforms(frames, every=every) + scene(int(t_ns[0]), entities) + rec


def closed_loop(t: NDArray[np.float64], x_ref: NDArray[np.float64], labels: Sequence[str],
                flown: Mapping[str, Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]]],
                notes: Mapping[str, Sequence[str]], every: int = 1) -> Recording:
    """The evaluate stage's closed-loop flights: per flight and controller
    ``/closed_loop/<label>/<controller>/state`` (state and motor thrusts; a diverged flight up to
    its divergence, the message in the channel's ``diverged`` metadata), the reference as
    ``/closed_loop/<label>/reference/state``; ``/tf`` frames ``<label>/<controller>`` and
    ``<label>/reference``; ``/scene`` with a marker on each frame and each reference path.

    ``t`` (N+1,) s; ``x_ref`` (K, N+1, 13); ``flown[controller][k]`` = ``(x (T', 13), u (T'-1, 4))``.
    """
    t_ns = np.atleast_1d(seconds_to_ns(t))
    t0 = int(t_ns[0])
    frames, entities = {}, []
    rec = Recording([], [])
    for i, label in enumerate(labels):
        rec += states(f"/closed_loop/{label}/reference/state", t_ns, x_ref[i], every=every)
        frames[f"{label}/reference"] = (t_ns, x_ref[i])
        entities += [path_entity(t0, f"{label}/reference_path", x_ref[i], "reference"),
                     vehicle_entity(t0, f"{label}/reference", f"{label}/reference", "reference")]
        for name, per_flight in flown.items():
            xs, us = per_flight[i]
            meta = {"diverged": notes[name][i]} if notes[name][i] else {}
            rec += states(f"/closed_loop/{label}/{name}/state", t_ns, xs, thrust=us, metadata=meta, every=every)
            frames[f"{label}/{name}"] = (t_ns, xs)
            entities.append(vehicle_entity(t0, f"{label}/{name}", f"{label}/{name}", "flown"))
    return frame_transforms(frames, every=every) + scene(t0, entities) + rec
