"""MCAP message building (pipeline.recording): the template encoder against canonical JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import recording
from pipeline.errors import DataError
from pipeline.provenance import canonical_json
from pipeline.rotation import quat_to_euler
from pipeline.state import INPUT_NAMES, STATE_NAMES


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    x = rng.standard_normal((n, 13)) * np.logspace(-8, 3, 13)
    x[:, 6:10] = rng.standard_normal((n, 4))
    return x


def test_state_messages_are_canonical_json_of_the_values():
    rng = np.random.default_rng(0)
    x, ref, u = random_states(rng, 6), random_states(rng, 6), rng.uniform(0, 1, (5, 4))
    x[2, 3] = -0.0
    t_ns = np.arange(6, dtype=np.int64) * 10_000_000
    rec = recording.states("/s", t_ns, x, ref, u)
    assert [m[1] for m in rec.messages] == t_ns.tolist()
    for k, (_, _, data) in enumerate(rec.messages):
        obj = {**dict(zip(STATE_NAMES, x[k].tolist())), **dict(zip(("roll", "pitch", "yaw"), quat_to_euler(x[k, 6:10]).tolist())),
               **{"ref_" + n: v for n, v in zip(STATE_NAMES, ref[k].tolist())},
               **{"ref_" + n: v for n, v in zip(("roll", "pitch", "yaw"), quat_to_euler(ref[k, 6:10]).tolist())}}
        if k < 5:
            obj.update(zip(INPUT_NAMES, u[k].tolist()))
        assert data == canonical_json(obj).encode()
    schema = rec.channels[0].schema
    assert set(schema["properties"]) == set(json.loads(rec.messages[0][2]))
    assert set(schema["required"]) == set(json.loads(rec.messages[-1][2]))


def test_frame_transforms_group_frames_by_time_and_stop_where_a_flight_stopped():
    rng = np.random.default_rng(1)
    a, b = random_states(rng, 4), random_states(rng, 2)
    t_a = np.array([0, 10, 20, 30], dtype=np.int64) * 1_000_000_000 // 10
    t_b = t_a + 1_000_000_000  # starts later, and stopped after two steps
    rec = recording.frame_transforms({"a/body": (t_a, a), "b/body": (t_b, b)})
    times = [m[1] for m in rec.messages]
    assert times == sorted(set(t_a.tolist()) | set(t_b[:2].tolist()))
    decoded = {t: json.loads(data) for _, t, data in rec.messages}
    for k, t in enumerate(t_a.tolist()):
        (frame,) = [f for f in decoded[t]["transforms"] if f["child_frame_id"] == "a/body"]
        q = a[k, 6:10] / np.linalg.norm(a[k, 6:10])
        expected = {"child_frame_id": "a/body", "parent_frame_id": "world",
                    "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
                    "translation": dict(zip("xyz", a[k, 0:3].tolist())),
                    "rotation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}}
        assert frame == expected
        assert canonical_json(frame) in rec.messages[times.index(t)][2].decode()
    # b stopped after two steps: at its third time only a's frame is published.
    assert [f["child_frame_id"] for f in decoded[int(t_b[2])]["transforms"]] == ["a/body"]
    assert [f["child_frame_id"] for f in decoded[int(t_b[1])]["transforms"]] == ["a/body", "b/body"]


def test_path_keeps_first_and_last_pose_and_at_most_the_cap():
    rng = np.random.default_rng(2)
    x = random_states(rng, 3 * recording.MAX_PATH_POSES)
    (_, t, data), = recording.path("/p", 7, x).messages
    poses = json.loads(data)["poses"]
    assert t == 7 and len(poses) == recording.MAX_PATH_POSES
    assert poses[0]["position"] == dict(zip("xyz", x[0, 0:3].tolist()))
    assert poses[-1]["orientation"]["w"] == x[-1, 6]


def test_non_finite_values_are_a_data_error():
    x = random_states(np.random.default_rng(3), 3)
    x[1, 4] = np.nan
    with pytest.raises(DataError, match=r"^/s: non-finite value at index \(1, 4\)"):
        recording.states("/s", np.arange(3, dtype=np.int64), x)
