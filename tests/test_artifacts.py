"""Artifact I/O and provenance: round trips, byte-reproducibility, atomicity, corruption."""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from pipeline import artifacts
from pipeline.artifacts import (
    McapAttachment,
    McapChannel,
    atomic_write,
    cleanup_stale_temps,
    json_record,
    load_npz,
    message_dict,
    read_mcap,
    read_provenance,
    save_npz,
    seconds_to_ns,
    write_mcap,
)
from pipeline.errors import ArtifactError
from pipeline.provenance import (
    SCHEMA_VERSION,
    UnknownSchemaVersion,
    build_provenance,
    code_version,
    fingerprint,
    package_versions,
    sha256_file,
    source_hash,
)
from pipeline.rotation import axis_angle_to_quat
from pipeline.recording import State

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def prov(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return build_provenance(
        "simulate", {"dt": 0.01, "flights": 3}, {}, tmp_path_factory.mktemp("a"), 7, ROOT
    )


def _arrays() -> dict:
    rng = np.random.default_rng(3)
    return {
        "x": rng.standard_normal((2, 5, 13)),
        "t": np.arange(5) * 0.01,
        "flight": np.arange(2, dtype=np.int64),
        "mask": np.array([True, False]),
        "gain": np.array(2.5),
        "empty": np.zeros((0, 13)),
        "label": "réglage ✓",
        "blank": "",
    }


# --------------------------------------------------------------------------------------------
# npz
# --------------------------------------------------------------------------------------------


def test_npz_round_trip_with_strings_and_provenance(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "simulate" / "trajectories.npz"
    written = _arrays()
    save_npz(path, written, prov)

    arrays, provenance = load_npz(path)
    assert provenance == prov
    assert sorted(arrays) == sorted(written)
    for key, value in written.items():
        if isinstance(value, str):
            assert arrays[key] == value and isinstance(arrays[key], str)
        else:
            assert arrays[key].dtype == value.dtype and arrays[key].shape == value.shape
            np.testing.assert_array_equal(arrays[key], value)

    # numpy's own reader (a second implementation) reads it without pickle.
    with np.load(path, allow_pickle=False) as npz:
        np.testing.assert_array_equal(npz["x"], written["x"])
        assert (
            npz["label"].dtype.kind == "U"
            and npz["label"].shape == ()
            and str(npz["label"]) == "réglage ✓"
        )
        assert json.loads(str(npz["__provenance__"])) == prov


def _zip_dated_by_clock() -> bytes:
    """A zip whose member date comes from the wall clock, as zipfile does by default."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        zf.writestr("x.txt", "x")
    return buffer.getvalue()


def test_npz_is_byte_identical_whatever_the_wall_clock(
    tmp_path: Path, prov: dict, monkeypatch
) -> None:
    first, second = tmp_path / "a" / "m.npz", tmp_path / "b" / "m.npz"
    save_npz(first, _arrays(), prov)
    reference = _zip_dated_by_clock()
    # Ten years later: a wall-clock leak would change the zip member dates.
    later = time.time() + 10 * 365 * 86400
    monkeypatch.setattr(time, "time", lambda: later)
    save_npz(second, _arrays(), prov)

    assert _zip_dated_by_clock() != reference  # the patched clock is seen by zipfile
    assert first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(first) as zf:
        infos = zf.infolist()
    assert [i.filename for i in infos] == sorted(i.filename for i in infos)
    assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    assert {i.external_attr >> 16 for i in infos} == {0o100644}


def test_npz_bytes_do_not_depend_on_memory_layout(tmp_path: Path, prov: dict) -> None:
    values = np.arange(12.0).reshape(3, 4)
    save_npz(tmp_path / "c.npz", {"a": values}, prov)
    save_npz(tmp_path / "f.npz", {"a": np.asfortranarray(values)}, prov)
    save_npz(tmp_path / "s.npz", {"a": np.arange(24.0).reshape(3, 8)[:, ::2] / 2}, prov)
    assert (tmp_path / "c.npz").read_bytes() == (tmp_path / "f.npz").read_bytes()
    assert (tmp_path / "c.npz").read_bytes() == (tmp_path / "s.npz").read_bytes()


def test_npz_refuses_object_arrays_and_reserved_names(tmp_path: Path, prov: dict) -> None:
    with pytest.raises(TypeError, match="pickle"):
        save_npz(tmp_path / "o.npz", {"o": np.array([{"a": 1}], dtype=object)}, prov)
    with pytest.raises(ValueError, match="__provenance__"):
        save_npz(tmp_path / "o.npz", {"__provenance__": np.zeros(1)}, prov)
    assert not list(tmp_path.iterdir())


def test_npz_missing_file_names_the_producing_stage(tmp_path: Path) -> None:
    with pytest.raises(
        ArtifactError, match=r"lifted\.npz: missing; run `python -m stages\.lift` first"
    ):
        load_npz(tmp_path / "lift" / "lifted.npz", producer="lift")


def test_truncated_npz_is_reported_at_every_length(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "m.npz"
    save_npz(path, {"x": np.arange(40.0).reshape(4, 10), "s": "abc"}, prov)
    data = path.read_bytes()
    bad = tmp_path / "bad.npz"
    for n in range(len(data)):
        bad.write_bytes(data[:n])
        with pytest.raises(ArtifactError, match=r"bad\.npz: corrupt npz"):
            load_npz(bad)


def test_npz_damaged_array_data_fails_its_crc(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "m.npz"
    x = np.arange(40.0)
    save_npz(path, {"x": x}, prov)
    data = bytearray(path.read_bytes())
    at = bytes(data).index(x[17].tobytes())  # a byte of the array payload itself
    data[at + 3] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=r"corrupt npz: member 'x\.npy': Bad CRC-32"):
        load_npz(path)


def test_npz_schema_missing_key_and_wrong_shapes(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "m.npz"
    save_npz(path, {"x": np.zeros((2, 5, 13)), "t": np.zeros(5), "u": np.zeros((2, 4, 4))}, prov)
    arrays, _ = load_npz(path, {"x": (None, "N1", 13), "t": ("N1",)})
    assert arrays["x"].shape == (2, 5, 13)

    with pytest.raises(ArtifactError, match=r"missing key 'K' \(has: t, u, x\)"):
        load_npz(path, {"x": (None, None, 13), "K": (3, 3)})
    with pytest.raises(
        ArtifactError, match=r"key 'x' has shape \(2, 5, 13\), expected \(\*, \*, 12\)"
    ):
        load_npz(path, {"x": (None, None, 12)})
    with pytest.raises(ArtifactError, match=r"key 't' has shape \(5,\), expected \(\*, \*\)"):
        load_npz(path, {"t": (None, None)})
    with pytest.raises(
        ArtifactError, match=r"key 't' has shape \(5,\), expected \(N\d?,\), but N = 2 in key 'x'"
    ):
        load_npz(path, {"x": ("N", None, 13), "t": ("N",)})
    # The same name must agree within one key too.
    with pytest.raises(ArtifactError, match=r"key 'u' has shape \(2, 4, 4\), expected \(M, M, 4\)"):
        load_npz(path, {"u": ("M", "M", 4)})


def test_npz_unknown_or_missing_schema_version(tmp_path: Path, prov: dict) -> None:
    # np.savez is an independent writer: a plain npz, and one from a future schema version.
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(
        UnknownSchemaVersion, match="unknown schema version: no __provenance__ member"
    ):
        load_npz(tmp_path / "plain.npz")
    future = dict(prov, schema_version=SCHEMA_VERSION + 1)
    np.savez(tmp_path / "future.npz", x=np.zeros(3), __provenance__=np.array(json.dumps(future)))
    with pytest.raises(UnknownSchemaVersion, match=rf"unknown schema version {SCHEMA_VERSION + 1}"):
        load_npz(tmp_path / "future.npz")
    with pytest.raises(UnknownSchemaVersion):
        read_provenance(tmp_path / "future.npz")
    with pytest.raises(UnknownSchemaVersion):
        save_npz(tmp_path / "w.npz", {"x": np.zeros(1)}, future)
    # A reader for standard npz files accepts the version this code writes.
    np.savez(tmp_path / "current.npz", x=np.ones(2), __provenance__=np.array(json.dumps(prov)))
    arrays, provenance = load_npz(tmp_path / "current.npz")
    assert provenance == prov and list(arrays) == ["x"]


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------


def test_exception_mid_write_keeps_old_file_and_leaves_no_temp(
    tmp_path: Path, prov: dict, monkeypatch
) -> None:
    path = tmp_path / "stage" / "m.npz"
    save_npz(path, {"a": np.zeros(3), "b": np.ones(3)}, prov)
    old = path.read_bytes()

    with pytest.raises(RuntimeError, match="boom"), atomic_write(path) as fh:
        fh.write(b"half an artifact")
        raise RuntimeError("boom")
    assert path.read_bytes() == old

    real = np.lib.format.write_array
    calls = []

    def failing(fp, array, **kw):  # fail after the first member is already in the zip
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real(fp, array, **kw)

    monkeypatch.setattr(np.lib.format, "write_array", failing)
    with pytest.raises(ArtifactError, match=r"m\.npz: cannot write: no space left on device"):
        save_npz(path, {"a": np.full(3, 5.0), "b": np.full(3, 6.0)}, prov)
    assert len(calls) == 2
    assert path.read_bytes() == old
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.npz"]


_KILLED_WRITER = """
import sys, time
import numpy as np
from pipeline import artifacts
from pipeline.provenance import parse_provenance
real = np.lib.format.write_array
def slow(fp, array, **kw):
    real(fp, array, **kw)
    if array.size > 1000:  # the big member is in the temp file; the zip is not finished
        fp.flush()
        print("mid-write", flush=True)
        time.sleep(60)
np.lib.format.write_array = slow
prov = parse_provenance(sys.argv[2], "argv")
artifacts.save_npz(sys.argv[1], {"big": np.ones((256, 1024)), "more": np.zeros(10)}, prov)
"""


def test_sigkill_mid_write_keeps_old_file_and_cleanup_removes_temp(
    tmp_path: Path, prov: dict
) -> None:
    path = tmp_path / "simulate" / "trajectories.npz"
    save_npz(path, {"x": np.arange(3.0)}, prov)
    old = path.read_bytes()

    child = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(path), json.dumps(prov)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout.readline().strip() == "mid-write"
        temp = path.with_name(f".{path.name}.tmp-{child.pid}")
        assert temp.stat().st_size > 1 << 20  # most of the 2 MiB member is on disk
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(timeout=30) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        child.stdout.close()

    assert path.read_bytes() == old
    arrays, _ = load_npz(path)
    np.testing.assert_array_equal(arrays["x"], np.arange(3.0))
    assert temp.exists()
    assert cleanup_stale_temps(path.parent) == [temp]
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


def test_cleanup_keeps_temps_of_running_writers(tmp_path: Path) -> None:
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = tmp_path / f".a.npz.tmp-{sleeper.pid}"
        own = tmp_path / f".b.npz.tmp-{os.getpid()}"
        unrelated = tmp_path / "notes.tmp-1"
        for p in (live, own, unrelated):
            p.write_bytes(b"x")
        assert cleanup_stale_temps(tmp_path) == [own]
        assert live.exists() and unrelated.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    assert cleanup_stale_temps(tmp_path) == [live]
    assert cleanup_stale_temps(tmp_path / "absent") == []


def _write_in_unprivileged_child(target: Path, prov: dict) -> str:
    """Try save_npz(target) in a forked child that has no root rights; return what it raised."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        try:
            os.close(read_end)
            if os.geteuid() == 0:  # root ignores permissions; become 'nobody'
                os.setgid(65534)
                os.setuid(65534)
            try:
                save_npz(target, {"x": np.zeros(2)}, prov)
                outcome = "no error"
            except ArtifactError as exc:
                outcome = f"ArtifactError: {exc}"
            except BaseException as exc:  # report anything else to the parent, not stderr
                outcome = f"{type(exc).__name__}: {exc}"
            os.write(write_end, outcome.encode())
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as fh:
        outcome = fh.read().decode()
    os.waitpid(pid, 0)
    return outcome


def test_unwritable_folder_raises_artifact_error(prov: dict, tmp_path: Path) -> None:
    # Outside tmp_path: pytest's base folder is private to root, which 'nobody' cannot enter.
    with tempfile.TemporaryDirectory() as base:
        os.chmod(base, 0o755)
        locked = Path(base) / "design"
        locked.mkdir(mode=0o555)
        os.chmod(locked, 0o555)
        outcome = _write_in_unprivileged_child(locked / "lqr.npz", prov)
        assert outcome == f"ArtifactError: {locked}: cannot write: permission denied"
        assert list(locked.iterdir()) == []
        os.chmod(locked, 0o755)

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ArtifactError, match=r"file/sub: cannot write: not a directory"):
        save_npz(blocker / "sub" / "x.npz", {"x": np.zeros(1)}, prov)


# --------------------------------------------------------------------------------------------
# MCAP
# --------------------------------------------------------------------------------------------


def _channels() -> list[McapChannel]:
    return [
        McapChannel("/quad/tf", FrameTransform),
        McapChannel("/quad/pose", PoseInFrame, {"flight": "0"}),
        McapChannel("/quad/state", State),
        McapChannel("/quad/unused", State),
    ]


def _messages(n: int = 40) -> list[tuple[str, int, object]]:
    ts = seconds_to_ns(np.arange(n) * 0.01)
    out = []
    for k, t in enumerate(ts):
        q = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), 0.05 * k)
        stamp = Timestamp(seconds=int(t) // 1_000_000_000, nanos=int(t) % 1_000_000_000)
        p = Vector3(x=0.1 * k, y=0.0, z=1.0)
        rotation = Quaternion(x=q[1], y=q[2], z=q[3], w=q[0])
        out.append(("/quad/state", int(t), State(p_z=1.0 + 0.5 * k, v_z=-0.25 * k)))
        out.append(("/quad/pose", int(t), PoseInFrame(timestamp=stamp, frame_id="world",
                                                      pose=Pose(position=p, orientation=rotation))))
        out.append(("/quad/tf", int(t), FrameTransform(timestamp=stamp, parent_frame_id="world",
                                                       child_frame_id="quad", translation=p, rotation=rotation)))
    # Given out of order on purpose: the writer sorts by (time, channel order).
    return out[::-1]


def _write_mcap(path: Path, prov: dict) -> None:
    write_mcap(
        path,
        _channels(),
        _messages(),
        {"config": json_record({"dt": 0.01}), "notes": {"who": "test"}},
        [McapAttachment("config.yaml", "application/yaml", b"dt: 0.01\n")],
        provenance=prov,
    )


def test_mcap_read_back_equals_what_was_written(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "evaluate" / "prediction.mcap"
    _write_mcap(path, prov)
    content = read_mcap(path)

    assert content.provenance == prov
    assert content.metadata == {
        "config": {"json": '{"dt":0.01}'},
        "notes": {"who": "test"},
        "provenance": json_record(prov),
    }
    assert content.attachments == (
        McapAttachment("config.yaml", "application/yaml", b"dt: 0.01\n", 0),
    )
    by_topic = {ch.topic: ch for ch in content.channels}
    assert list(by_topic) == [ch.topic for ch in _channels()]
    for channel in _channels():
        info = by_topic[channel.topic]
        expected = sorted(
            ((t, m) for topic, t, m in _messages() if topic == channel.topic), key=lambda e: e[0]
        )
        assert content.messages.get(channel.topic, []) == [(t, message_dict(m)) for t, m in expected]
        assert info.schema_name == channel.schema_name and info.schema_encoding == "protobuf"
        # The schema is the message's FileDescriptorSet, as Foxglove and mcap-protobuf-support read it.
        assert info.schema_data == build_file_descriptor_set(channel.message_type).SerializeToString(
            deterministic=True)
        assert info.message_encoding == "protobuf" and info.metadata == dict(channel.metadata)
        assert info.message_count == len(expected)
        assert (info.start_ns, info.end_ns) == (
            (expected[0][0], expected[-1][0]) if expected else (None, None)
        )
    assert content.time_range == (0, 390_000_000) and content.message_count == 120

    # The mcap library's own indexed reader sees the same file: order, sequence, publish time.
    rank = {ch.topic: i for i, ch in enumerate(_channels())}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        seen = [
            (c.topic, m.log_time, m.publish_time, m.sequence)
            for _, c, m in reader.iter_messages(log_time_order=False)
        ]
    assert [(t, rank[topic]) for topic, t, _, _ in seen] == sorted(
        (t, rank[topic]) for topic, t, _, _ in seen
    )
    assert all(t == pub for _, t, pub, _ in seen)
    assert [s for topic, _, _, s in seen if topic == "/quad/tf"] == list(range(40))
    assert summary.statistics.message_count == 120
    assert all(chunk.compression == "zstd" for chunk in summary.chunk_indexes)


def test_mcap_is_byte_identical_whatever_the_wall_clock(
    tmp_path: Path, prov: dict, monkeypatch
) -> None:
    _write_mcap(tmp_path / "a.mcap", prov)
    later = time.time() + 10 * 365 * 86400
    monkeypatch.setattr(time, "time", lambda: later)
    monkeypatch.setattr(time, "time_ns", lambda: int(later * 1e9))
    _write_mcap(tmp_path / "b.mcap", prov)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_truncated_mcap_is_reported_at_every_length(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "m.mcap"
    write_mcap(
        path, _channels()[:1], [m for m in _messages(5) if m[0] == "/quad/tf"], provenance=prov
    )
    data = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    for n in range(len(data)):
        bad.write_bytes(data[:n])
        with pytest.raises(ArtifactError, match=r"bad\.mcap: corrupt MCAP: "):
            read_mcap(bad)


def _chunk_payload(data: bytes) -> range:
    """Byte range of the first chunk's compressed records, from the file's own chunk index."""
    index = make_reader(io.BytesIO(data)).get_summary().chunk_indexes[0]
    # Chunk record: opcode, length, start, end, size, crc, compression string, data length, data.
    head = 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(index.compression) + 8
    return range(index.chunk_start_offset + head, index.chunk_start_offset + index.chunk_length)


def test_flipped_byte_in_chunk_fails_the_crc(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "m.mcap"
    _write_mcap(path, prov)
    data = path.read_bytes()
    only_crc_sees_it = 0
    for at in _chunk_payload(data)[::5]:
        damaged = bytearray(data)
        damaged[at] ^= 0x01
        path.write_bytes(bytes(damaged))
        with pytest.raises(ArtifactError, match="corrupt MCAP"):
            read_mcap(path)
        try:
            list(make_reader(io.BytesIO(bytes(damaged)), validate_crcs=False).iter_messages())
        except Exception:
            continue
        only_crc_sees_it += 1  # the chunk decompresses and parses; just its CRC is wrong
    assert only_crc_sees_it > 0


def test_every_single_bit_flip_in_an_mcap_is_detected(tmp_path: Path, prov: dict) -> None:
    path = tmp_path / "m.mcap"
    write_mcap(
        path,
        _channels()[:2],
        [m for m in _messages(4) if m[0] != "/quad/state"],
        {"config": json_record({"dt": 0.01})},
        [McapAttachment("a.txt", "text/plain", b"hi")],
        provenance=prov,
    )
    data = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    for at in range(len(data)):
        damaged = bytearray(data)
        damaged[at] ^= 1 << (at % 8)
        bad.write_bytes(bytes(damaged))
        with pytest.raises(ArtifactError, match="corrupt MCAP"):
            read_mcap(bad)


def test_mcap_without_provenance_or_with_unknown_version(tmp_path: Path, prov: dict) -> None:
    from mcap.writer import Writer

    with open(tmp_path / "foreign.mcap", "wb") as fh:
        writer = Writer(fh)
        writer.start()
        schema = writer.register_schema("s", "jsonschema", b"{}")
        channel = writer.register_channel("/x", "json", schema)
        writer.add_message(channel, log_time=5, data=b'{"a":1}', publish_time=5)
        writer.finish()
    with pytest.raises(UnknownSchemaVersion, match="no 'provenance' metadata record"):
        read_mcap(tmp_path / "foreign.mcap")
    content = read_mcap(tmp_path / "foreign.mcap", require_provenance=False)
    assert content.provenance is None and content.messages == {"/x": [(5, {"a": 1})]}

    future = dict(prov, schema_version=SCHEMA_VERSION + 7)
    with open(tmp_path / "future.mcap", "wb") as fh:
        writer = Writer(fh)
        writer.start()
        writer.add_metadata("provenance", {"json": json.dumps(future)})
        writer.finish()
    for read in (read_mcap, read_provenance):
        with pytest.raises(
            UnknownSchemaVersion, match=rf"unknown schema version {SCHEMA_VERSION + 7}"
        ):
            read(tmp_path / "future.mcap")


def test_mcap_holds_non_finite_values_and_rejects_float_times_and_wrong_types(tmp_path: Path, prov: dict) -> None:
    channels = _channels()[2:3]
    # Protobuf floats hold NaN and inf: a prediction that blew up is recorded as it is.
    write_mcap(tmp_path / "n.mcap", channels, [("/quad/state", 10, State(p_z=float("nan"), v_z=float("-inf")))],
               provenance=prov)
    ((t, msg),) = read_mcap(tmp_path / "n.mcap").messages["/quad/state"]
    assert t == 10 and np.isnan(msg["p_z"]) and msg["v_z"] == -np.inf and "p_x" not in msg
    (tmp_path / "n.mcap").unlink()
    with pytest.raises(ValueError, match="integer number of ns"):
        write_mcap(tmp_path / "n.mcap", channels, [("/quad/state", 0.5, State(p_z=0.0))], provenance=prov)
    with pytest.raises(TypeError, match="is a FrameTransform, not koopman_quad.State"):
        write_mcap(tmp_path / "n.mcap", channels, [("/quad/state", 0, FrameTransform())], provenance=prov)
    assert not list(tmp_path.iterdir())


def test_seconds_to_ns_is_exact_on_a_time_grid() -> None:
    k = np.arange(100_001)
    np.testing.assert_array_equal(seconds_to_ns(k * 0.001), k * 1_000_000)
    assert seconds_to_ns(2.5) == 2_500_000_000 and isinstance(seconds_to_ns(2.5), int)
    with pytest.raises(ValueError):
        seconds_to_ns(-0.1)


# --------------------------------------------------------------------------------------------
# Provenance
# --------------------------------------------------------------------------------------------


def test_build_provenance_records_inputs_relative_with_sha256(tmp_path: Path, prov: dict) -> None:
    upstream = tmp_path / "simulate" / "trajectories.npz"
    save_npz(upstream, {"x": np.zeros(4)}, prov)
    code_root = _tree(tmp_path / "code")
    record = build_provenance(
        "lift", {"kind": "rbf", "centres": (1, 2)}, {"traj": upstream}, tmp_path, None, code_root
    )
    assert record["inputs"] == {
        "simulate/trajectories.npz": hashlib.sha256(upstream.read_bytes()).hexdigest()
    }
    assert record["config"] == {"centres": [1, 2], "kind": "rbf"}
    assert (
        record["schema_version"] == SCHEMA_VERSION
        and record["seed"] is None
        and record["stage"] == "lift"
    )
    assert record["code"] == code_version(code_root)
    assert record["versions"] == package_versions()
    assert record == build_provenance(
        "lift",
        {"kind": "rbf", "centres": (1, 2)},
        {"traj": "simulate/trajectories.npz"},
        tmp_path,
        None,
        code_root,
    )
    json.dumps(record, allow_nan=False)  # JSON-ready

    with pytest.raises(ArtifactError, match="input 'x' missing"):
        build_provenance("lift", {}, {"x": "nowhere.npz"}, tmp_path, None, ROOT)
    outside = tmp_path.parent / f"{tmp_path.name}-outside.npz"
    outside.write_bytes(b"x")
    try:
        with pytest.raises(ArtifactError, match="outside artifacts_dir"):
            build_provenance("lift", {}, {"x": outside}, tmp_path, None, ROOT)
    finally:
        outside.unlink()


def test_fingerprint_tracks_what_decides_a_rerun(prov: dict) -> None:
    base = fingerprint(prov)
    assert fingerprint(json.loads(json.dumps(prov))) == base
    assert (
        fingerprint({**prov, "code": {**prov["code"], "commit": "0" * 40, "dirty": True}}) == base
    )
    changed = [
        {**prov, "versions": {**prov["versions"], "numpy": "0.0"}},
        {**prov, "config": {**prov["config"], "dt": 0.02}},
        {**prov, "seed": 8},
        {**prov, "stage": "lift"},
        {**prov, "inputs": {"a.npz": "0" * 64}},
        {**prov, "code": {**prov["code"], "source_hash": "f" * 64}},
        {**prov, "schema_version": 2},
    ]
    assert len({fingerprint(p) for p in changed} | {base}) == len(changed) + 1


def _tree(base: Path) -> Path:
    for rel, text in {
        "pipeline/a.py": "x = 1\n",
        "stages/s.py": "y = 2\n",
        "conf/c.yaml": "k: 1\n",
    }.items():
        (base / rel).parent.mkdir(parents=True, exist_ok=True)
        (base / rel).write_text(text)
    return base


def test_source_hash_follows_sources_only(tmp_path: Path) -> None:
    one, two = _tree(tmp_path / "one"), _tree(tmp_path / "two")
    h = source_hash(one)
    assert source_hash(two) == h  # location does not matter
    (one / "pipeline" / "notes.txt").write_text("ignored")
    (one / "README.md").write_text("ignored")
    assert source_hash(one) == h
    (one / "conf" / "c.yaml").write_text("k: 2\n")
    assert source_hash(one) != h
    (two / "pipeline" / "a.py").rename(two / "pipeline" / "b.py")
    assert source_hash(two) not in (h, source_hash(one))


def test_code_version_inside_and_outside_git(tmp_path: Path) -> None:
    plain = _tree(tmp_path / "plain")
    assert code_version(plain) == {"commit": None, "dirty": None, "source_hash": source_hash(plain)}

    repo = _tree(tmp_path / "repo")
    env = {
        **os.environ,
        "GIT_AUTHOR_NAME": "t",
        "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t",
        "GIT_COMMITTER_EMAIL": "t@t",
        "GIT_CONFIG_GLOBAL": os.devnull,
    }
    for cmd in (["init", "-q"], ["add", "."], ["commit", "-q", "-m", "x"]):
        subprocess.run(["git", "-C", str(repo), *cmd], check=True, env=env, capture_output=True)
    head = subprocess.run(
        ["git", "-C", str(repo), "rev-parse", "HEAD"], check=True, capture_output=True, text=True
    ).stdout.strip()
    assert code_version(repo) == {"commit": head, "dirty": False, "source_hash": source_hash(repo)}
    (repo / "stages" / "s.py").write_text("y = 3\n")
    assert code_version(repo) == {"commit": head, "dirty": True, "source_hash": source_hash(repo)}


def test_package_versions_come_from_metadata() -> None:
    import mcap
    import scipy

    versions = package_versions()
    assert versions["numpy"] == np.__version__ and versions["scipy"] == scipy.__version__
    assert versions["mcap"] == mcap.__version__
    assert {"torch", "control", "hydra-core", "python"} <= set(versions)


def test_sha256_file_matches_hashlib_and_reports_missing(tmp_path: Path) -> None:
    path = tmp_path / "blob"
    payload = os.urandom(3 * (1 << 20) + 5)  # crosses the read-block boundary
    path.write_bytes(payload)
    assert sha256_file(path) == hashlib.sha256(payload).hexdigest()
    with pytest.raises(ArtifactError, match="missing"):
        sha256_file(tmp_path / "nope")


def test_provenance_has_no_wall_clock(tmp_path: Path, monkeypatch) -> None:
    code_root = _tree(tmp_path / "code")
    first = build_provenance("simulate", {"dt": 0.01}, {}, tmp_path, 7, code_root)
    later = time.time() + 10 * 365 * 86400
    monkeypatch.setattr(time, "time", lambda: later)
    monkeypatch.setattr(time, "time_ns", lambda: int(later * 1e9))
    assert build_provenance("simulate", {"dt": 0.01}, {}, tmp_path, 7, code_root) == first


def test_atomic_write_is_reused_for_other_files(tmp_path: Path) -> None:
    path = tmp_path / "report" / "table.csv"
    with atomic_write(path) as fh:
        fh.write(b"a,b\n1,2\n")
        assert not path.exists()  # nothing visible until the write completes
    assert path.read_bytes() == b"a,b\n1,2\n"
    assert [p.name for p in path.parent.iterdir()] == ["table.csv"]
    assert artifacts.temp_path(path).name == f".table.csv.tmp-{os.getpid()}"
