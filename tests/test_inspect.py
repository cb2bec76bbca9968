"""`python -m pipeline.inspect` and verify_tree on a small synthetic artifact tree."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from pipeline.artifacts import McapChannel, json_record, load_npz, save_npz, write_mcap
from pipeline.errors import ArtifactError
from pipeline.inspect import (
    CORRUPT,
    INCOMPLETE,
    MISSING_INPUT,
    OK,
    STALE,
    STATUSES,
    UNKNOWN_SCHEMA_VERSION,
    main,
    stage_statuses,
    verify_artifact,
    verify_tree,
)
from pipeline.provenance import build_provenance, manifest_bytes, manifest_record

ROOT = Path(__file__).resolve().parents[1]

# Names other than the stages' real outputs, so that no schema of pipeline.schemas applies to
# these small synthetic arrays (schemas are checked on the real tree in test_bad_inputs).
SIM_NPZ = "simulate/flights.npz"
SIM_MCAP = "simulate/trajectories.mcap"
LIFTED = "lift/snapshots.npz"
MODEL = "identify/fit.npz"
PREDICTION = "evaluate/prediction.mcap"


def _poses(n: int) -> list:
    return [
        (
            "/quad/pose",
            k * 10_000_000,
            PoseInFrame(frame_id="world", pose=Pose(position=Vector3(z=0.1 * k))),
        )
        for k in range(n)
    ]


def _write_manifest(root: Path, stage: str, extra: tuple[str, ...] = ()) -> None:
    """The manifest a stage writes: every file of its folder (and ``extra`` root files)."""
    folder = root / stage
    files = [p.relative_to(root).as_posix() for p in sorted(folder.rglob("*"))
             if p.is_file() and p.name != "manifest.json" and not p.name.startswith(".")]
    outputs = {rel: hashlib.sha256((root / rel).read_bytes()).hexdigest() for rel in [*files, *extra]}
    (folder / "manifest.json").write_bytes(manifest_bytes(manifest_record(stage, "0" * 64, outputs)))


def _write_simulation(root: Path, scale: float = 1.0) -> None:
    prov = build_provenance("simulate", {"dt": 0.01, "flights": 2}, {}, root, 4, ROOT)
    save_npz(root / SIM_NPZ, {"x": scale * np.ones((2, 5, 13)), "t": np.arange(5) * 0.01}, prov)
    channels = [McapChannel("/quad/pose", PoseInFrame)]
    write_mcap(
        root / SIM_MCAP,
        channels,
        _poses(200),
        {"config": json_record(prov["config"])},
        provenance=prov,
    )
    _write_manifest(root, "simulate")


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """simulate (npz + mcap) -> lift -> identify -> evaluate (which also reads the simulation)."""
    root = tmp_path / "artifacts"
    _write_simulation(root)
    lift = build_provenance("lift", {"kind": "rbf"}, {"trajectories": SIM_NPZ}, root, None, ROOT)
    save_npz(root / LIFTED, {"z": np.ones((3, 3)), "lifting": '{"kind": "rbf"}'}, lift)
    identify = build_provenance("identify", {"rcond": 1e-10}, {"lifted": LIFTED}, root, None, ROOT)
    save_npz(root / MODEL, {"A": np.eye(3), "B": np.zeros((3, 4))}, identify)
    evaluate = build_provenance(
        "evaluate", {}, {"model": MODEL, "trajectories": SIM_NPZ}, root, None, ROOT
    )
    channels = [McapChannel("/quad/pose", PoseInFrame)]
    write_mcap(root / PREDICTION, channels, _poses(3), provenance=evaluate)
    for stage in ("lift", "identify", "evaluate"):
        _write_manifest(root, stage)
    return root


def _statuses(root: Path, deep: bool = True) -> dict[str, str]:
    return {r.path: r.status for r in verify_tree(root, deep=deep)}


def _flip_chunk_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    chunk = make_reader(io.BytesIO(bytes(data))).get_summary().chunk_indexes[0]
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01
    path.write_bytes(bytes(data))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pipeline.inspect", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_verify_tree_all_ok_in_dag_order(tree: Path) -> None:
    results = verify_tree(tree)
    order = [r.path for r in results]
    assert sorted(order) == sorted([SIM_NPZ, SIM_MCAP, LIFTED, MODEL, PREDICTION])
    assert order.index(SIM_NPZ) < order.index(LIFTED) < order.index(MODEL) < order.index(PREDICTION)
    assert all(r.status == OK and r.detail == "" for r in results)
    by_path = {r.path: r for r in results}
    assert (
        by_path[PREDICTION].inputs == (MODEL, SIM_NPZ) and by_path[PREDICTION].stage == "evaluate"
    )
    assert by_path[LIFTED].sha256 == hashlib.sha256((tree / LIFTED).read_bytes()).hexdigest()
    assert stage_statuses(results) == {"simulate": OK, "lift": OK, "identify": OK, "evaluate": OK}


def test_changed_input_makes_downstream_stale(tree: Path) -> None:
    _write_simulation(tree, scale=2.0)  # a valid rerun of simulate with other results
    results = {r.path: r for r in verify_tree(tree)}
    assert results[SIM_NPZ].status == OK and results[SIM_MCAP].status == OK
    assert (results[LIFTED].status, results[LIFTED].detail) == (
        STALE,
        f"input {SIM_NPZ} changed since this was written",
    )
    assert (results[MODEL].status, results[MODEL].detail) == (STALE, f"upstream {LIFTED} is stale")
    assert results[PREDICTION].status == STALE  # it reads the simulation directly too
    assert stage_statuses(list(results.values()))["lift"] == STALE


def test_deleted_input_is_a_missing_input(tree: Path) -> None:
    (tree / LIFTED).unlink()
    statuses = _statuses(tree)
    assert statuses[LIFTED] == INCOMPLETE  # its manifest lists it
    assert statuses[MODEL] == MISSING_INPUT
    assert statuses[PREDICTION] == STALE and statuses[SIM_NPZ] == OK
    result = verify_artifact(tree / MODEL, tree)
    assert result.detail == f"input {LIFTED} is missing"


def test_damaged_files_are_corrupt(tree: Path) -> None:
    _flip_chunk_byte(tree / SIM_MCAP)
    data = (tree / MODEL).read_bytes()
    (tree / MODEL).write_bytes(data[: len(data) // 2])
    statuses = _statuses(tree)
    assert statuses[SIM_MCAP] == CORRUPT and statuses[MODEL] == CORRUPT
    assert statuses[SIM_NPZ] == OK and statuses[LIFTED] == OK
    assert statuses[PREDICTION] == STALE
    detail = verify_artifact(tree / SIM_MCAP, tree).detail
    # The flipped byte breaks the zstd frame or, where it still decompresses, the chunk's CRC.
    assert detail.startswith("corrupt MCAP: ") and ("crc" in detail.lower() or "decompression" in detail)
    # The quick listing reads only the indexed metadata, but the manifest's hash still differs.
    assert _statuses(tree, deep=False)[SIM_MCAP] == CORRUPT
    assert "sha256 differs from simulate/manifest.json" in {
        r.path: r for r in verify_tree(tree, deep=False)}[SIM_MCAP].detail


def test_unknown_schema_version(tree: Path) -> None:
    _, provenance = load_npz(tree / LIFTED)
    future = dict(provenance, schema_version=99)
    np.savez(tree / LIFTED, z=np.ones((3, 3)), __provenance__=np.array(json.dumps(future)))
    statuses = _statuses(tree)
    assert statuses[LIFTED] == UNKNOWN_SCHEMA_VERSION
    assert statuses[MODEL] == STALE  # its recorded hash of the lifted file no longer matches


def test_each_artifact_gets_exactly_one_of_the_six_statuses(tree: Path) -> None:
    (tree / "extra").mkdir()
    prov = build_provenance("extra", {}, {"model": MODEL}, tree, None, ROOT)
    save_npz(tree / "extra" / "a.npz", {"v": np.zeros(1)}, prov)
    (tree / MODEL).write_bytes(b"not a zip")  # corrupt; extra/a.npz becomes stale
    _write_simulation(tree, scale=3.0)  # lift becomes stale
    (tree / SIM_MCAP).unlink()
    np.savez(tree / "evaluate" / "old.npz", x=np.zeros(1))  # no provenance at all
    statuses = _statuses(tree)
    assert statuses == {
        SIM_NPZ: OK,
        SIM_MCAP: INCOMPLETE,
        LIFTED: STALE,
        MODEL: CORRUPT,
        PREDICTION: STALE,
        "extra/a.npz": STALE,
        "evaluate/old.npz": UNKNOWN_SCHEMA_VERSION,
    }
    (tree / LIFTED).unlink()
    assert set(_statuses(tree).values()) <= set(STATUSES)
    assert verify_artifact(tree / "extra" / "a.npz", tree).status == STALE


def test_temp_files_are_not_artifacts(tree: Path) -> None:
    (tree / "lift" / ".lifted.npz.tmp-12345").write_bytes(b"partial")
    (tree / "lift" / ".hidden.npz").write_bytes(b"partial")
    assert set(_statuses(tree)) == {SIM_NPZ, SIM_MCAP, LIFTED, MODEL, PREDICTION}


def test_a_folder_of_several_trees(tree: Path) -> None:
    shutil.copytree(tree, tree.parent / "other")
    _write_simulation(tree.parent / "other", scale=5.0)
    statuses = _statuses(tree.parent)
    assert statuses[f"artifacts/{MODEL}"] == OK and statuses[f"artifacts/{PREDICTION}"] == OK
    assert statuses[f"other/{LIFTED}"] == STALE and statuses[f"other/{MODEL}"] == STALE
    lifted = {r.path: r for r in verify_tree(tree.parent)}[f"other/{LIFTED}"]
    assert lifted.inputs == (f"other/{SIM_NPZ}",)
    assert lifted.detail == f"input other/{SIM_NPZ} changed since this was written"


def test_verify_tree_needs_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="not a folder"):
        verify_tree(tmp_path / "nope")


def test_cli_on_npz_mcap_and_folder(tree: Path) -> None:
    npz = _cli(str(tree / LIFTED))
    assert npz.returncode == 0 and npz.stderr == ""
    assert "(3, 3)  float64" in npz.stdout and '"{\\"kind\\": \\"rbf\\"}"' in npz.stdout
    assert "stage lift" in npz.stdout and SIM_NPZ in npz.stdout

    mcap = _cli(str(tree / SIM_MCAP))
    assert mcap.returncode == 0, mcap.stderr
    assert (
        "/quad/pose  foxglove.PoseInFrame [protobuf/protobuf]  200 msgs  0.000000 s .. 1.990000 s"
        in mcap.stdout
    )
    assert (
        'config.json = {"dt":0.01,"flights":2}' in mcap.stdout and "stage simulate" in mcap.stdout
    )

    folder = _cli(str(tree))
    assert folder.returncode == 0
    lines = folder.stdout.splitlines()
    assert "stage simulate: ok" in lines and "stage evaluate: ok" in lines
    assert f"      <- {LIFTED}" in lines

    listing = json.loads(_cli(str(tree), "--json").stdout)
    assert listing["stages"] == {"simulate": OK, "lift": OK, "identify": OK, "evaluate": OK}


def test_cli_verify_exit_codes(tree: Path) -> None:
    good = _cli(str(tree), "--verify")
    assert good.returncode == 0 and good.stdout.splitlines()[-1] == "verify: 5 ok"

    _flip_chunk_byte(tree / SIM_MCAP)
    _write_simulation(tree, scale=2.0)  # rewrites (repairs) the mcap and changes the npz
    _flip_chunk_byte(tree / PREDICTION)
    bad = _cli(str(tree), "--verify", "--json")
    assert bad.returncode == 1 and bad.stderr == ""
    report = json.loads(bad.stdout)
    assert report["ok"] is False
    assert {a["path"]: a["status"] for a in report["artifacts"]} == {
        SIM_NPZ: OK,
        SIM_MCAP: OK,
        LIFTED: STALE,
        MODEL: STALE,
        PREDICTION: CORRUPT,
    }

    one = _cli(str(tree / LIFTED), "--verify")  # artifacts_dir found from the recorded inputs
    assert (
        one.returncode == 1
        and one.stdout.strip()
        == f"{LIFTED}: stale (input {SIM_NPZ} changed since this was written)"
    )
    assert _cli(str(tree / SIM_NPZ), "--verify").returncode == 0


def test_cli_errors_are_one_line(tree: Path, tmp_path: Path, capsys) -> None:
    missing = _cli(str(tmp_path / "nothing"))
    assert missing.returncode == 2 and missing.stdout == ""
    assert missing.stderr == f"error: {tmp_path / 'nothing'}: no such file or folder\n"

    data = (tree / MODEL).read_bytes()
    (tree / MODEL).write_bytes(data[:100])
    assert main([str(tree / MODEL)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tree / MODEL}: corrupt npz") and err.count("\n") == 1
    assert main([str(tree / MODEL), "--verify", "--artifacts-dir", str(tree)]) == 1
    assert capsys.readouterr().out.startswith(f"{MODEL}: corrupt (corrupt npz")

    (tmp_path / "notes.txt").write_text("x")
    assert main([str(tmp_path / "notes.txt")]) == 2
    assert "not an artifact" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# verify from the manifests: every output of every type, nothing unlisted
# --------------------------------------------------------------------------------------------


def _with_report(tree: Path) -> None:
    """evaluate's other outputs: a table in its folder and report.md at the root."""
    (tree / "evaluate" / "nrmse.csv").write_text("group,mean\nposition,0.3\n")
    (tree / "report.md").write_text("# report\n")
    _write_manifest(tree, "evaluate", extra=("report.md",))


def test_every_listed_output_of_any_type_is_rehashed(tree: Path) -> None:
    _with_report(tree)
    statuses = _statuses(tree)
    assert statuses["evaluate/nrmse.csv"] == OK and statuses["report.md"] == OK
    with (tree / "evaluate" / "nrmse.csv").open("a") as fh:
        fh.write("velocity,1.0\n")  # a hand-edited table
    (tree / "report.md").write_text("# edited\n")
    results = {r.path: r for r in verify_tree(tree)}
    assert results["evaluate/nrmse.csv"].status == CORRUPT
    assert "sha256 differs from evaluate/manifest.json" in results["evaluate/nrmse.csv"].detail
    assert results["report.md"].status == CORRUPT
    assert results[PREDICTION].status == OK  # the MCAP itself is intact


def test_missing_listed_output_and_unlisted_file_are_incomplete(tree: Path) -> None:
    _with_report(tree)
    (tree / "report.md").unlink()  # killed before the root file was written, say
    (tree / "lift" / "extra.npz").write_bytes((tree / LIFTED).read_bytes())
    (tree / "identify" / "notes.txt").write_text("not an output\n")
    results = {r.path: r for r in verify_tree(tree)}
    assert (results["report.md"].status, results["report.md"].detail) == (
        INCOMPLETE, "missing, but listed in evaluate/manifest.json")
    assert results["lift/extra.npz"].status == INCOMPLETE
    assert results["identify/notes.txt"].detail == "not listed in identify/manifest.json"
    assert stage_statuses(list(results.values()))["identify"] == INCOMPLETE
    assert _cli(str(tree), "--verify").returncode == 1


@pytest.mark.parametrize("content", [None, "[1, 2]", '"text"', "{not json", '{"stage": "lift"}',
                                     '{"stage": "lift", "fingerprint": "' + "0" * 64
                                     + '", "outputs": {"../../etc/passwd": "' + "0" * 64 + '"}}'])
def test_stage_without_a_sound_manifest_is_incomplete(tree: Path, content: str | None) -> None:
    manifest = tree / "lift" / "manifest.json"
    if content is None:
        manifest.unlink()
    else:
        manifest.write_text(content)
    results = {r.path: r for r in verify_tree(tree)}
    assert results[LIFTED].status == INCOMPLETE
    if content is not None:
        assert results["lift/manifest.json"].status == CORRUPT
        assert results["lift/manifest.json"].detail.startswith("corrupt manifest")
    proc = _cli(str(tree), "--verify")
    assert proc.returncode == 1 and proc.stderr == "", proc.stderr


def test_a_swap_killed_midway_is_incomplete(tree: Path) -> None:
    (tree / ".staging").mkdir()
    (tree / ".staging" / "identify.commit").write_text('{"root_files": []}\n')
    results = {r.path: r for r in verify_tree(tree)}
    assert results[MODEL].status == INCOMPLETE and "killed while swapping" in results[MODEL].detail


def test_fifo_and_device_never_hang(tree: Path, tmp_path: Path) -> None:
    """Opening a FIFO without a writer, or reading /dev/zero, would block or never end."""
    fifo = tree / "lift" / "pipe.npz"
    os.mkfifo(fifo)
    (tree / "evaluate" / "zero.mcap").symlink_to("/dev/zero")
    results = {r.path: r for r in verify_tree(tree)}
    assert results["lift/pipe.npz"].status == CORRUPT
    assert results["lift/pipe.npz"].detail == "is a FIFO, not a regular file"
    assert results["evaluate/zero.mcap"].detail == "is a character device, not a regular file"
    for path in (fifo, tree / "evaluate" / "zero.mcap"):
        proc = _cli(str(path))
        assert proc.returncode == 2 and "not a regular file" in proc.stderr, proc.stderr
        assert proc.stderr.count("\n") == 1


def test_a_root_file_whose_stage_is_gone(tree: Path) -> None:
    _with_report(tree)
    shutil.rmtree(tree / "evaluate")
    (tree / "README.md").write_text("notes\n")  # documentation is not an output
    results = {r.path: r for r in verify_tree(tree)}
    assert results["report.md"].status == INCOMPLETE
    assert "README.md" not in results
