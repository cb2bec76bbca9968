"""ROS 2 bags in MCAP: read the topics of a flight (:func:`read`), write our flights as one (:func:`write_bag`).

Messages are decoded with ``mcap-ros2-support`` from the message definitions the bag itself
carries (a ROS 2 MCAP bag stores each type's ``.msg`` text), so any message package reads,
px4_msgs included, without a ROS installation. Topics are mapped in ``ingest.ros2``:

- ``odometry`` (nav_msgs/msg/Odometry: pose in the header frame, twist in the child frame), or
  ``pose`` (geometry_msgs/msg/PoseStamped) with ``twist`` (geometry_msgs/msg/TwistStamped);
- ``imu`` (sensor_msgs/msg/Imu), optional: body rates from the gyro instead of the twist;
- ``input``: any message with a numeric array field ``input_field`` (px4_msgs/msg/ActuatorMotors
  ``control``, std_msgs/msg/Float64MultiArray ``data``); its first four entries.

Stamps: ``header.stamp`` where the message has a header, else px4_msgs' ``timestamp`` (us), else
the bag's log time (``stamp: log`` uses the log time throughout).
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.ingest import Streams, stream
from pipeline.rotation import quat_conjugate, quat_multiply

#: Metadata record of a bag written by :func:`write_bag`: the vehicle flown.
VEHICLE_METADATA = "koopman_quad_vehicle"

_HEADER = """builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""
_ODOMETRY = f"""std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
================================================================================
MSG: std_msgs/Header
{_HEADER}
================================================================================
MSG: geometry_msgs/PoseWithCovariance
geometry_msgs/Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
================================================================================
MSG: geometry_msgs/TwistWithCovariance
geometry_msgs/Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""
_FLOAT64_ARRAY = """std_msgs/MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
std_msgs/MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride"""
#: Message definitions :func:`write_bag` writes (and tests use for px4_msgs).
DEFINITIONS: dict[str, str] = {
    "nav_msgs/msg/Odometry": _ODOMETRY,
    "std_msgs/msg/Float64MultiArray": _FLOAT64_ARRAY,
    "px4_msgs/msg/ActuatorMotors": "uint64 timestamp\nuint64 timestamp_sample\nuint16 reversible_flags\n"
                                   "float32[12] control",
}


def _stamp(msg: Any, log_time: int, use_header: bool) -> float:
    if use_header:
        header = getattr(msg, "header", None)
        if header is not None:
            return header.stamp.sec + 1e-9 * header.stamp.nanosec
        if hasattr(msg, "timestamp"):
            return 1e-6 * msg.timestamp
    return 1e-9 * log_time


def _vec(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def _quat(q: Any) -> list[float]:
    return [q.w, q.x, q.y, q.z]


def _field(msg: Any, name: str, topic: str, path: str) -> Any:
    value = msg
    for part in name.split("."):
        if not hasattr(value, part):
            raise DataError(f"{path}: topic {topic} ({type(msg).__name__}) has no field {name!r}")
        value = getattr(value, part)
    return value


def read(path: str, cfg: Mapping[str, Any]) -> Streams:
    """The flight streams of the ROS 2 bag ``path`` (topics from ``cfg["ros2"]``).

    Raises
    ------
    ArtifactError
        The file is missing or not an MCAP file.
    DataError
        A mapped topic is not in the bag, or a message lacks a field (naming the topic / field).
    """
    topics = cfg["ros2"]
    use_header = topics["stamp"] == "header"
    if topics["stamp"] not in ("header", "log"):
        raise ConfigError("ros2.stamp", f"must be header or log, got {topics['stamp']!r}")
    wanted = {role: topics[role] for role in ("odometry", "pose", "twist", "imu", "input") if topics[role]}
    if "odometry" not in wanted and not ("pose" in wanted and "twist" in wanted):
        raise ConfigError("ros2.odometry", "set an odometry topic, or both ros2.pose and ros2.twist")
    rows: dict[str, list] = {role: [] for role in wanted}
    by_topic = {name: role for role, name in wanted.items()}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            present = {c.topic for c in summary.channels.values()} if summary else set()
            for role, topic in wanted.items():
                if summary is not None and topic not in present:
                    raise DataError(f"{path}: no topic {topic} (ingest.ros2.{role}); the bag has: "
                                    f"{', '.join(sorted(present)) or 'no topics'}")
            vehicle = {}
            for record in reader.iter_metadata():
                if record.name == VEHICLE_METADATA:
                    vehicle = json.loads(record.metadata["params"])
            for _, channel, message, msg in reader.iter_decoded_messages(topics=list(by_topic)):
                rows[by_topic[channel.topic]].append((_stamp(msg, message.log_time, use_header), msg))
    except FileNotFoundError:
        raise ArtifactError(path, "missing") from None
    except (McapError, OSError, ValueError, KeyError) as exc:
        if isinstance(exc, DataError):
            raise
        raise ArtifactError(path, f"not a readable ROS 2 MCAP bag: {' '.join(str(exc).split())}") from None
    for role, found in rows.items():
        if not found:
            raise DataError(f"{path}: topic {wanted[role]} (ingest.ros2.{role}) has no messages")

    def column(role: str, get) -> tuple[np.ndarray, np.ndarray]:
        t = [s for s, _ in rows[role]]
        return np.array(t), np.array([get(m) for _, m in rows[role]], dtype=np.float64)

    signals: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if "odometry" in wanted:
        odom = wanted["odometry"]
        signals["position"] = column("odometry", lambda m: _vec(_field(m, "pose.pose.position", odom, path)))
        signals["attitude"] = column("odometry", lambda m: _quat(_field(m, "pose.pose.orientation", odom, path)))
        signals["velocity"] = column("odometry", lambda m: _vec(_field(m, "twist.twist.linear", odom, path)))
        signals["angular_velocity"] = column("odometry", lambda m: _vec(_field(m, "twist.twist.angular", odom, path)))
    else:
        pose, twist = wanted["pose"], wanted["twist"]
        signals["position"] = column("pose", lambda m: _vec(_field(m, "pose.position", pose, path)))
        signals["attitude"] = column("pose", lambda m: _quat(_field(m, "pose.orientation", pose, path)))
        signals["velocity"] = column("twist", lambda m: _vec(_field(m, "twist.linear", twist, path)))
        signals["angular_velocity"] = column("twist", lambda m: _vec(_field(m, "twist.angular", twist, path)))
    if "imu" in wanted:
        imu = wanted["imu"]
        signals["angular_velocity"] = column("imu", lambda m: _vec(_field(m, "angular_velocity", imu, path)))
    field = topics["input_field"]
    signals["input"] = column("input", lambda m: list(_field(m, field, wanted["input"], path))[:4])
    return Streams({name: stream(t, v, name, f"{path} ({name})") for name, (t, v) in signals.items()}, vehicle)


def _time(seconds: float) -> dict[str, int]:
    ns = int(round(seconds * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def bag_bytes(t: np.ndarray, x: np.ndarray, inputs: Mapping[str, np.ndarray], vehicle: Mapping[str, Any],
              odometry: str = "/odom", gap: float = 1.0) -> bytes:
    """Flights as one ROS 2 MCAP bag: nav_msgs/Odometry (ENU/FLU, twist in the body frame) and each
    input as std_msgs/Float64MultiArray, one flight after the other in time.

    Parameters
    ----------
    t : (N+1,) array
        Time of each flight's samples, s (from 0).
    x : (K, N+1, 13) array
        States (:mod:`pipeline.state`).
    inputs
        Topic -> (K, N, 4) inputs of every step (our thrusts in N on ``/thrusts``; rotor speeds).
    vehicle
        Vehicle parameters, stored as the bag's ``koopman_quad_vehicle`` metadata.
    gap
        Seconds between one flight's end and the next's start (a gap the ingest splits at).

    Notes
    -----
    Stamps are whole nanoseconds, flights start at whole seconds, and the bag is written without
    wall-clock data, so the same flights give the same bytes. ``python -m stages.export`` writes
    the flights of ``simulate/trajectories.npz`` this way.
    """
    duration = float(t[-1])
    with io.BytesIO() as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="koopman-quad")
        encoders, channels = {}, {}
        kinds = {odometry: "nav_msgs/msg/Odometry", **{topic: "std_msgs/msg/Float64MultiArray" for topic in inputs}}
        for topic, kind in kinds.items():
            schema = writer.register_schema(kind, "ros2msg", DEFINITIONS[kind].encode())
            channels[topic] = writer.register_channel(topic, "cdr", schema)
            encoders[topic] = serialize_dynamic(kind, DEFINITIONS[kind])[kind]
        zero36 = [0.0] * 36
        for k in range(x.shape[0]):
            t0 = float(np.ceil((k * (duration + gap)) or 0.0))
            q = x[k, :, 6:10]
            # The twist is in the child (body) frame: v_body = R^T v_world.
            v_body = quat_multiply(quat_multiply(quat_conjugate(q), np.concatenate(
                [np.zeros((q.shape[0], 1)), x[k, :, 3:6]], axis=1)), q)[:, 1:]
            for i in range(x.shape[1]):
                stamp = t0 + float(t[i])
                ns = int(round(stamp * 1e9))
                p, w = x[k, i, 0:3], x[k, i, 10:13]
                msg = {"header": {"stamp": _time(stamp), "frame_id": "map"}, "child_frame_id": "base_link",
                       "pose": {"pose": {"position": dict(zip("xyz", map(float, p))),
                                         "orientation": dict(zip("wxyz", map(float, q[i])))}, "covariance": zero36},
                       "twist": {"twist": {"linear": dict(zip("xyz", map(float, v_body[i]))),
                                           "angular": dict(zip("xyz", map(float, w)))}, "covariance": zero36}}
                writer.add_message(channels[odometry], ns, encoders[odometry](msg), ns, sequence=i)
                if i < x.shape[1] - 1:
                    layout = {"dim": [{"label": "motor", "size": 4, "stride": 4}], "data_offset": 0}
                    for topic, u in inputs.items():
                        writer.add_message(channels[topic], ns, encoders[topic](
                            {"layout": layout, "data": [float(v) for v in u[k, i]]}), ns, sequence=i)
        writer.add_metadata(VEHICLE_METADATA, {"params": json.dumps(dict(vehicle), sort_keys=True)})
        writer.finish()
        return fh.getvalue()
