"""The catalogue of bad inputs: each fails with one line on stderr, exit code 2, no traceback and
nothing (half-)written.

Corrupt artifacts are fed to the stage that reads them and to ``python -m pipeline.inspect
--verify``. Upstream artifacts are built once per module (the tiny flights of test_stages) and
every test works on its own copy.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import struct
import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.artifacts import PROVENANCE_KEY, load_npz, read_mcap, save_npz
from test_stages import REPO, TINY

SIM_NPZ = "simulate/trajectories.npz"
SIM_MCAP = "simulate/trajectories.mcap"
LIFTED = "lift/lifted.npz"
MODEL = "identify/model.npz"
LQR = "design/lqr.npz"


def run(module: str, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``python -m module args`` from the repository, without HYDRA_FULL_ERROR unless ``env`` sets it."""
    full_env = dict(os.environ, PYTHONHASHSEED="0")
    full_env.pop("HYDRA_FULL_ERROR", None)
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, capture_output=True,
                          text=True, env=full_env, timeout=300)


def stage(name: str, root: Path, *overrides: str, env: dict[str, str] | None = None):
    """``python -m stages.<name>`` on the tiny flights into ``root``."""
    return run(f"stages.{name}", f"artifacts_dir={root}", *TINY, *overrides, env=env)


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file below ``folder``."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def temp_files(folder: Path) -> list[Path]:
    return sorted(folder.rglob(".*.tmp-*"))


def error_line(proc: subprocess.CompletedProcess, code: int = 2) -> str:
    """The single stderr line of a clean failure with exit status ``code``."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == code, f"exit {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 1, proc.stderr
    return lines[0]


def assert_clean_failure(proc: subprocess.CompletedProcess, folder: Path, before: dict[str, str],
                         *needles: str) -> str:
    """One line naming every needle, and ``folder`` exactly as it was (nothing written)."""
    line = error_line(proc)
    for needle in needles:
        assert needle in line, line
    assert snapshot(folder) == before
    assert not temp_files(folder)
    return line


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """simulate -> lift -> identify -> design on tiny flights (evaluate is not needed)."""
    root = tmp_path_factory.mktemp("built") / "tree"
    for name in ("simulate", "lift", "identify", "design"):
        proc = stage(name, root)
        assert proc.returncode == 0, proc.stderr
    return root


@pytest.fixture
def tree(built: Path, tmp_path: Path) -> Path:
    """A private copy of the built tree."""
    return Path(shutil.copytree(built, tmp_path / "tree"))


# --------------------------------------------------------------------------------------------
# Damaging artifacts
# --------------------------------------------------------------------------------------------


def rewrite_npz(path: Path, change: Callable[[dict], None]) -> None:
    """Apply ``change`` to the arrays of ``path`` and write them back with the same provenance."""
    arrays, provenance = load_npz(path)
    change(arrays)
    save_npz(path, arrays, provenance)


def truncate(path: Path, fraction: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


def flip_byte(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


def npz_member_middle(path: Path, member: str) -> int:
    """Offset of the middle byte of ``member``'s stored data in the zip file."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    with path.open("rb") as fh:
        fh.seek(info.header_offset)
        header = fh.read(30)
    name_len, extra_len = struct.unpack("<HH", header[26:30])
    return info.header_offset + 30 + name_len + extra_len + info.compress_size // 2


def mcap_chunk_middle(path: Path) -> int:
    """Offset of the middle byte of the MCAP's middle chunk (inside its compressed records)."""
    with path.open("rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    chunk = chunks[len(chunks) // 2]
    return chunk.chunk_start_offset + chunk.chunk_length // 2


def set_schema_version(path: Path, version: int) -> None:
    """Rewrite the provenance member of an npz with another schema version (nothing else)."""
    with zipfile.ZipFile(path) as zf:
        members = {info.filename: zf.read(info) for info in zf.infolist()}
    key = f"{PROVENANCE_KEY}.npy"
    record = json.loads(str(np.lib.format.read_array(io.BytesIO(members[key]))))
    record["schema_version"] = version
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.array(json.dumps(record)))
    members[key] = buffer.getvalue()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)


def verify_statuses(root: Path) -> tuple[int, dict[str, str]]:
    """Exit status of ``pipeline.inspect ROOT --verify --json`` and each artifact's status."""
    proc = run("pipeline.inspect", str(root), "--verify", "--json")
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc.returncode, {a["path"]: a["status"] for a in json.loads(proc.stdout)["artifacts"]}


def assert_verify_reports(root: Path, rel: str, status: str) -> None:
    code, statuses = verify_statuses(root)
    assert code == 1 and statuses[rel] == status, statuses
    single = run("pipeline.inspect", str(root / rel), "--verify", "--artifacts-dir", str(root))
    assert single.returncode == 1 and not single.stderr, single.stderr
    assert single.stdout.startswith(f"{rel}: {status} ("), single.stdout


# --------------------------------------------------------------------------------------------
# Missing and corrupt artifacts
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "producer"), [("lift", "simulate"), ("identify", "lift")])
def test_missing_upstream_names_the_stage_to_run(tmp_path: Path, name: str, producer: str):
    assert_clean_failure(stage(name, tmp_path / "tree"), tmp_path, {},
                         f"python -m stages.{producer}", "missing")


def test_missing_upstream_in_a_partial_tree(tree: Path):
    (tree / MODEL).unlink()
    before = snapshot(tree)
    assert_clean_failure(stage("design", tree, "force=true"), tree, before, MODEL,
                         "python -m stages.identify")


@pytest.mark.parametrize(("rel", "reader"), [
    (SIM_NPZ, "lift"), (LIFTED, "identify"), (MODEL, "design"), (LQR, "evaluate"),
])
def test_truncated_npz(tree: Path, rel: str, reader: str):
    truncate(tree / rel)
    before = snapshot(tree)
    assert_clean_failure(stage(reader, tree), tree, before, rel, "corrupt npz")
    assert_verify_reports(tree, rel, "corrupt")


def test_flipped_byte_in_an_npz_member(tree: Path):
    flip_byte(tree / LIFTED, npz_member_middle(tree / LIFTED, "z.npy"))
    before = snapshot(tree)
    assert_clean_failure(stage("identify", tree), tree, before, LIFTED, "corrupt npz", "z.npy")
    assert_verify_reports(tree, LIFTED, "corrupt")


@pytest.mark.parametrize("damage", ["truncated", "flipped"])
def test_corrupt_mcap(tree: Path, damage: str):
    """No stage reads the flight MCAP; inspect reports it, and simulate does not take it as up to date."""
    path = tree / SIM_MCAP
    if damage == "truncated":
        truncate(path, 2 / 3)
    else:
        flip_byte(path, mcap_chunk_middle(path))
    assert_verify_reports(tree, SIM_MCAP, "corrupt")
    described = run("pipeline.inspect", str(path))
    assert "corrupt MCAP" in error_line(described) and SIM_MCAP in error_line(described)
    rerun = stage("simulate", tree)
    assert rerun.returncode == 0 and "up to date" not in rerun.stdout, rerun.stdout + rerun.stderr
    assert read_mcap(path).message_count > 0


@pytest.mark.parametrize(("rel", "reader", "change", "needle"), [
    (LIFTED, "identify", lambda a: a.pop("z_next"), "missing key 'z_next'"),
    (LIFTED, "identify", lambda a: a.update(u=a["u"][:, :3].copy()), "key 'u' has shape"),
    (MODEL, "design", lambda a: a.update(A=a["A"][:-1].copy()), "key 'A' has shape"),
    (SIM_NPZ, "lift", lambda a: a.pop("labels"), "missing key 'labels'"),
])
def test_npz_with_a_missing_key_or_a_wrong_shape(tree: Path, rel: str, reader: str, change,
                                                 needle: str):
    rewrite_npz(tree / rel, change)
    before = snapshot(tree)
    assert_clean_failure(stage(reader, tree), tree, before, rel, needle)
    # The file itself is a sound artifact; what was computed from the original is now stale.
    code, statuses = verify_statuses(tree)
    downstream = {LIFTED: MODEL, MODEL: LQR, SIM_NPZ: LIFTED}[rel]
    assert code == 1 and statuses[downstream] == "stale", statuses


def test_unknown_schema_version(tree: Path):
    set_schema_version(tree / MODEL, 99)
    before = snapshot(tree)
    assert_clean_failure(stage("design", tree), tree, before, MODEL, "unknown schema version 99")
    assert_verify_reports(tree, MODEL, "unknown schema version")


@pytest.mark.parametrize(("key", "value", "needle"), [
    ("x", np.nan, "x: flight train/helix/zero/1 step 17 "), ("u", np.inf, "u: flight test/helix/zero/0 step 17 "),
])
def test_non_finite_flight_data(tree: Path, key: str, value: float, needle: str):
    flight = 1 if key == "x" else 4  # train/helix/zero/1, test/helix/zero/0

    def poison(arrays: dict) -> None:
        arrays[key] = arrays[key].copy()
        arrays[key][flight, 17, 2] = value

    rewrite_npz(tree / SIM_NPZ, poison)
    before = snapshot(tree)
    line = assert_clean_failure(stage("lift", tree), tree, before, SIM_NPZ, needle)
    assert "not finite" in line


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("override", "needle"), [
    ("simulate.dt=0", "simulate.dt: must be > 0"),
    ("simulate.dt=-0.01", "simulate.dt: must be > 0"),
    ("simulate.dt=nan", "simulate.dt: must be finite"),
    ("vehicle.mass=-0.18", "vehicle.mass: must be > 0"),
    ("vehicle.mass=inf", "vehicle.mass: must be finite"),
    ("vehicle.inertia=[2.5e-4,-2.32e-4,3.738e-4]", "vehicle.inertia: must be positive definite"),
    ("vehicle.inertia=[2.5e-4,0.0,3.738e-4]", "vehicle.inertia: must be positive definite"),
    ("vehicle.inertia=[2.5e-4,2.32e-4]", "vehicle.inertia: must be positive definite"),
    ("simulate.dt=fast", "simulate.dt=fast"),
    ("simulate.train.n_per_case=2.5", "simulate.train.n_per_case"),
    ("simulate.n_trajectorie=3", "simulate.n_trajectorie"),
    ("simulate.families.helix.family=spiral", "simulate.train.families.helix.family: unknown trajectory family 'spiral'"),
    ("+simulate.nonsense=3", "simulate.nonsense: Key 'nonsense' not in 'SimulateConfig'"),
    ("simulate.train.n_per_case=0", "simulate.train.n_per_case: the training mixture has no flights"),
    ("simulate.families.helix.params.radius=[5.0,1.0]", "simulate.families.helix.params.radius: inverted range"),
    ("vehicle.motor_thrust_max=0.3", "vehicle.motor_thrust_max: below hover thrust"),
])
def test_bad_simulate_config(tmp_path: Path, override: str, needle: str):
    assert_clean_failure(stage("simulate", tmp_path / "tree", override), tmp_path, {}, needle)


@pytest.mark.parametrize(("name", "override", "needle"), [
    ("lift", "lift.observables=[{name:x},{name:bogus}]", "lift.observables: unknown observable 'bogus'"),
    ("identify", "identify.method=magic", "identify.method: unknown method 'magic'"),
    ("design", "design.r_diag=[1,1,0,1]", "design.r_diag: not positive definite"),
    ("design", "design.r_diag=[1,-1,1,1]", "design.r_diag: not positive definite"),
    ("design", "design.r_diag=[1,1,nan,1]", "design.r_diag: must be finite"),
    ("design", "design.q_diag=[1,1,1,1,1,1,1,1,1,1,1,-1]", "design.q_diag: not positive semi-definite"),
    ("design", "design.q_diag=[1,1,1]", "design.q_diag: must have 12 entries"),
    ("design", "design.uncontrollable=maybe", "design.uncontrollable"),
])
def test_bad_stage_config(tree: Path, name: str, override: str, needle: str):
    before = snapshot(tree)
    assert_clean_failure(stage(name, tree, override), tree, before, needle)


def test_cuda_requested_where_there_is_none(tree: Path):
    before = snapshot(tree)
    # Hiding every GPU makes "none exists" true on any machine.
    proc = stage("identify", tree, "identify.device=cuda", env={"CUDA_VISIBLE_DEVICES": ""})
    assert_clean_failure(proc, tree, before, "identify.device", "CUDA")


@pytest.mark.parametrize("name", ["simulate", "identify"])
def test_artifacts_dir_below_a_regular_file(tmp_path: Path, name: str):
    (tmp_path / "afile").write_text("not a folder\n")
    before = snapshot(tmp_path)
    assert_clean_failure(stage(name, tmp_path / "afile" / "x"), tmp_path, before,
                         "artifacts_dir", "afile")


def test_artifacts_dir_in_proc():
    target = Path("/proc/koopman-quad-bad-inputs/x")
    line = error_line(stage("simulate", target))
    assert line.startswith("error: artifacts_dir: ") and "/proc" in line
    assert not target.parent.exists()


# --------------------------------------------------------------------------------------------
# Data that cannot give a model or a controller
# --------------------------------------------------------------------------------------------

BIG_RBF = "lift.observables=[{name:const},{name:x},{name:rbf,coords:[p_x,p_y,p_z],n_centres:%d}]"


@pytest.mark.parametrize(("overrides", "failing", "needle"), [
    # 4 training flights of 8 steps: 32 snapshots for p + m = 29 + 4 regressors.
    (("simulate.duration=0.08",), "identify", "too few snapshots: M = 32 < q = p + m = 33"),
    # 140 training states, 140 RBF centres: p + m = 158 regressors.
    (("simulate.duration=0.35", BIG_RBF % 140), "identify", "too few snapshots: M = 140 < q = p + m = 158"),
    (("simulate.duration=0.35", BIG_RBF % 200), "lift", "n_centres=200 exceeds the 140 training states"),
])
def test_too_few_snapshots_for_the_lifted_dimension(tmp_path: Path, overrides, failing: str,
                                                    needle: str):
    root = tmp_path / "tree"
    proc = stage("reproduce", root, *overrides)
    line = error_line(proc)
    assert needle in line
    if failing == "identify":
        assert LIFTED in line
    assert not (root / failing).exists() and not (root / "evaluate").exists()
    assert not temp_files(root)


def test_unstabilisable_crafted_model(tree: Path):
    """A lifted coordinate made an unstable mode (lambda = 1.5) that no input reaches."""
    names: list[str] = []

    def decouple(arrays: dict) -> None:
        names.extend(str(n) for n in arrays["names"])
        j = names.index("sin(p_x)")
        a, b = arrays["A"].copy(), arrays["B"].copy()
        a[j, :] = a[:, j] = 0.0
        a[j, j] = 1.5
        b[j, :] = 0.0
        arrays.update(A=a, B=b)

    rewrite_npz(tree / MODEL, decouple)
    before = snapshot(tree)
    assert_clean_failure(stage("design", tree), tree, before, "model is not stabilisable",
                         "lambda=1.5000", "sin(p_x)")


def test_paper_protocol_without_exclusion_is_not_stabilisable(tmp_path: Path):
    """Unexcited PD flights leave unstable lifted modes with no input coupling (README)."""
    root = tmp_path / "tree"
    proc = stage("reproduce", root, "experiment=paper", "design.uncontrollable=error")
    assert "model is not stabilisable: modes lambda=" in error_line(proc)
    assert (root / MODEL).is_file() and not (root / "design").exists()
    assert not (root / "evaluate").exists() and not temp_files(root)


def test_hydra_full_error_keeps_the_traceback(tmp_path: Path):
    proc = stage("simulate", tmp_path / "tree", "simulate.dt=-1", env={"HYDRA_FULL_ERROR": "1"})
    assert proc.returncode != 0 and "Traceback" in proc.stderr
    assert "ConfigError: simulate.dt: must be > 0" in proc.stderr
    assert not (tmp_path / "tree").exists()


def test_model_with_an_unfitted_rbf_lifting(tree: Path):
    """A lifting whose RBF centres were lost is refused when loaded, not when first used."""
    from pipeline.observables import Lifting

    unfitted = Lifting.from_config([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_centres": 3}])
    rewrite_npz(tree / MODEL, lambda arrays: arrays.update(lifting=unfitted.to_json()))
    before = snapshot(tree)
    assert_clean_failure(stage("design", tree), tree, before, "identify/model.npz",
                         "RBF centres missing")


@pytest.mark.parametrize(("override", "needle"), [
    ("evaluate.horizons=[0]", "evaluate.horizons: must be a non-empty list of steps >= 1"),
    ("controller.pid.position_kp=-1", "controller.pid.position_kp: must be > 0"),
    ("design.r_diag=[1,1,0,1]", "design.r_diag: not positive definite"),
    ("identify.method=magic", "identify.method: unknown method 'magic'"),
])
def test_a_late_stage_config_fails_before_any_stage_runs(tmp_path: Path, override: str, needle: str):
    root = tmp_path / "tree"
    assert_clean_failure(run("stages.reproduce", f"artifacts_dir={root}", *TINY, override), tmp_path, {},
                         needle)
    assert not root.exists()
