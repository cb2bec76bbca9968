"""MCAP message building (pipeline.recording): protobuf against the protobuf library itself."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from scipy.spatial.transform import Rotation

from pipeline import recording
from pipeline.artifacts import message_dict
from pipeline.rotation import quat_to_euler, quat_to_rotmat
from pipeline.state import INPUT_NAMES


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    x = rng.standard_normal((n, 13)) * np.logspace(-8, 3, 13)
    x[:, 6:10] = rng.standard_normal((n, 4))
    return x


def _plot_values(x: np.ndarray) -> np.ndarray:
    return np.hstack([x[:, 0:6], quat_to_euler(x[:, 6:10]), x[:, 10:13]])


def test_state_messages_are_the_protobuf_librarys_bytes_of_the_values():
    rng = np.random.default_rng(0)
    x, ref, u = random_states(rng, 6), random_states(rng, 6), rng.uniform(0, 1, (5, 4))
    x[2, 3] = -0.0
    x[3, 0] = np.nan  # a blown-up state is recorded as it is
    t_ns = np.arange(6, dtype=np.int64) * 10_000_000
    rec = recording.states("/s", t_ns, x, ref, u)
    assert [m[1] for m in rec.messages] == t_ns.tolist()
    names = recording.PLOT_NAMES + tuple("ref_" + n for n in recording.PLOT_NAMES)
    values = np.hstack([_plot_values(x), _plot_values(ref)])
    for k, (_, _, data) in enumerate(rec.messages):
        fields = dict(zip(names, values[k].tolist()))
        if k < 5:
            fields.update(zip(INPUT_NAMES, u[k].tolist()))
        assert data == recording.State(**fields).SerializeToString()
        decoded = message_dict(recording.State.FromString(data))
        assert set(decoded) == set(fields)  # the last state carries no thrust field at all
        np.testing.assert_array_equal(np.float32([decoded[n] for n in names]), np.float32(values[k]))
    assert rec.channels[0].schema_name == recording.STATE_SCHEMA_NAME


def test_every_nth_step_is_recorded_and_the_last_one_too():
    rng = np.random.default_rng(4)
    x, u = random_states(rng, 10), rng.uniform(0, 1, (9, 4))
    t_ns = np.arange(10, dtype=np.int64) * 7
    rec = recording.states("/s", t_ns, x, thrust=u, every=4)
    assert [t for _, t, _ in rec.messages] == [0, 28, 56, 63]
    last = message_dict(recording.State.FromString(rec.messages[-1][2]))
    assert not set(INPUT_NAMES) & set(last)
    assert recording.record_every(0.03, 0.01) == 3 and recording.record_every(0.001, 0.01) == 1
    for bad in (0.0, -1.0, float("nan"), True, "0.03"):
        with pytest.raises(ValueError, match="seconds > 0"):
            recording.record_every(bad, 0.01)


def test_frame_transforms_group_frames_by_time_and_stop_where_a_flight_stopped():
    rng = np.random.default_rng(1)
    a, b = random_states(rng, 4), random_states(rng, 2)
    t_a = np.array([0, 10, 20, 30], dtype=np.int64) * 1_000_000_000 // 10
    t_b = t_a + 1_000_000_000  # starts later, and stopped after two steps
    rec = recording.frame_transforms({"a/body": (t_a, a), "b/body": (t_b, b)})
    times = [m[1] for m in rec.messages]
    assert times == sorted(set(t_a.tolist()) | set(t_b[:2].tolist()))
    decoded = {t: message_dict(FrameTransforms.FromString(data)) for _, t, data in rec.messages}
    for k, t in enumerate(t_a.tolist()):
        (frame,) = [f for f in decoded[t]["transforms"] if f["child_frame_id"] == "a/body"]
        assert frame["parent_frame_id"] == "world"
        assert frame["timestamp"] == {"seconds": t // 1_000_000_000, "nanos": t % 1_000_000_000}
        assert frame["translation"] == dict(zip("xyz", a[k, 0:3].tolist()))
        o = frame["rotation"]
        # scipy reads (x, y, z, w): it must give the same body -> world rotation as our (w, x, y, z).
        np.testing.assert_allclose(Rotation.from_quat([o["x"], o["y"], o["z"], o["w"]]).as_matrix(),
                                   quat_to_rotmat(a[k, 6:10] / np.linalg.norm(a[k, 6:10])), atol=1e-14)
    # b stopped after two steps: at its third time only a's frame is published.
    assert [f["child_frame_id"] for f in decoded[int(t_b[2])]["transforms"]] == ["a/body"]
    assert [f["child_frame_id"] for f in decoded[int(t_b[1])]["transforms"]] == ["a/body", "b/body"]


def test_scene_draws_each_vehicle_on_its_frame_and_each_path_within_the_cap():
    rng = np.random.default_rng(2)
    x = random_states(rng, 3 * recording.MAX_PATH_POINTS)
    rec = recording.scene(7, [recording.vehicle_entity(7, "f/vehicle", "f/body", "flown"),
                              recording.path_entity(7, "f/reference", x, "reference")])
    ((topic, t, data),) = rec.messages
    vehicle, path = message_dict(SceneUpdate.FromString(data))["entities"]
    assert topic == "/scene" and t == 7
    assert vehicle["frame_id"] == "f/body" and vehicle["frame_locked"] and len(vehicle["cubes"]) == 3
    (line,) = path["lines"]
    assert path["frame_id"] == "world" and len(line["points"]) == recording.MAX_PATH_POINTS
    assert line["points"][0] == dict(zip("xyz", x[0, 0:3].tolist()))
    assert line["points"][-1] == dict(zip("xyz", x[-1, 0:3].tolist()))
