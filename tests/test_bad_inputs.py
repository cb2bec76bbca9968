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
import signal
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from mcap.reader import make_reader

from pipeline.artifacts import PROVENANCE_KEY, load_npz, read_mcap, save_npz
from stages import design as design_stage
from stages import evaluate as evaluate_stage
from stages import identify as identify_stage
from stages import lift as lift_stage
from stages import report as report_stage
from stages import reproduce as reproduce_stage
from stages import simulate as simulate_stage
from stages._store import TREE_LOCK, FolderLock, Staging, lock_path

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
    """Relative path -> sha256 of every file below ``folder`` but the (empty) lock files."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and ".locks" not in p.parts}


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
    ("x", np.nan, "key 'x' is not finite (NaN or inf) at index [1, 17, 2]"),
    ("u", np.inf, "key 'u' is not finite (NaN or inf) at index [4, 17, 2]"),
])
def test_non_finite_flight_data(tree: Path, key: str, value: float, needle: str):
    flight = 1 if key == "x" else 4  # train/helix/zero/1, test/helix/zero/0

    def poison(arrays: dict) -> None:
        arrays[key] = arrays[key].copy()
        arrays[key][flight, 17, 2] = value

    rewrite_npz(tree / SIM_NPZ, poison)
    before = snapshot(tree)
    assert_clean_failure(stage("lift", tree), tree, before, SIM_NPZ, needle)


def test_flights_without_a_training_split(tree: Path):
    """lift lifts only the training flights; a trajectories.npz with none is refused, naming it."""
    def all_test(arrays: dict) -> None:
        arrays["split"] = np.full(arrays["split"].shape, "test")

    rewrite_npz(tree / SIM_NPZ, all_test)
    before = snapshot(tree)
    assert_clean_failure(stage("lift", tree), tree, before, SIM_NPZ, "no training flights to lift")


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
    ("simulate.train.n_per_cas=3", "simulate.train.n_per_cas"),
    ("simulate.test.yaw_modes=[zero,upside_down]", "simulate.test.yaw_modes: unknown yaw mode 'upside_down'"),
    ("+simulate.train.counts.helix=-1", "simulate.train.counts.helix: must be an integer >= 0"),
    ("simulate.families.helix.family=spiral", "simulate.families.helix.family: unknown trajectory family 'spiral'"),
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
    ("identify", "identify.bilinear=[nope]", "identify.bilinear: 'nope' is not a coordinate of the lifting"),
    ("identify", "identify.control_observables=[{name:x},{name:R_omega}]",
     "identify.control_observables: 'R_omega[0,0]' is not a coordinate of the lifted data"),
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
LINEAR = ("identify.bilinear=[]", "identify.input_quadratic=false",
          "identify.control_observables=null")  # one linear model on those observables


@pytest.mark.parametrize(("overrides", "failing", "needle"), [
    # 4 training flights of 8 steps: 32 snapshots for p + m = 29 + 4 regressors.
    # (improved's predictor: 57 coordinates, 4 + 72 + 10 input columns with the bilinear terms)
    (("simulate.duration=0.08",), "identify", "too few snapshots: M = 32 < q = p + m = 143"),
    # 140 training states, 140 RBF centres: p + m = 158 regressors.
    (("simulate.duration=0.35", BIG_RBF % 140, *LINEAR), "identify", "too few snapshots: M = 140 < q = p + m = 158"),
    (("simulate.duration=0.35", BIG_RBF % 200, *LINEAR), "lift", "n_centres=200 exceeds the 140 training states"),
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
        j = names.index("p_x")
        a, b = arrays["A"].copy(), arrays["B"].copy()
        a[j, :] = a[:, j] = 0.0
        a[j, j] = 1.5
        b[j, :] = 0.0
        arrays.update(A=a, B=b)

    rewrite_npz(tree / MODEL, decouple)
    before = snapshot(tree)
    assert_clean_failure(stage("design", tree), tree, before, "model is not stabilisable",
                         "lambda=1.5000", "'p_x'")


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
    ("controller=[]", "controller: no controller selected"),
    ("design.r_diag=[1,1,0,1]", "design.r_diag: not positive definite"),
    ("identify.method=magic", "identify.method: unknown method 'magic'"),
])
def test_a_late_stage_config_fails_before_any_stage_runs(tmp_path: Path, override: str, needle: str):
    root = tmp_path / "tree"
    assert_clean_failure(run("stages.reproduce", f"artifacts_dir={root}", *TINY, override), tmp_path, {},
                         needle)
    assert not root.exists()


# --------------------------------------------------------------------------------------------
# In-process cases: the task function Hydra would call, on a composed config (no start-up cost)
# --------------------------------------------------------------------------------------------

MODULES = {"simulate": simulate_stage, "lift": lift_stage, "identify": identify_stage,
           "design": design_stage, "evaluate": evaluate_stage, "reproduce": reproduce_stage}


def in_process(capsys, name: str, root: Path, *overrides: str) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of stage ``name`` run in this process into ``root``."""
    capsys.readouterr()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose("config", overrides=[f"artifacts_dir={root}", *TINY, *overrides])
    try:
        MODULES[name].main.task(cfg)
        code = 0
    except SystemExit as stop:
        code = int(stop.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def one_line(code: int, err: str, expected_code: int = 2) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == expected_code, (code, err)
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[0]


def assert_refused(capsys, name: str, tree: Path, *overrides: str, needles: tuple[str, ...],
                   code: int = 2) -> str:
    """Stage ``name`` fails with one line naming ``needles``; nothing in ``tree`` changed."""
    before = snapshot(tree)
    status, _, err = in_process(capsys, name, tree, *overrides)
    line = one_line(status, err, code)
    for needle in needles:
        assert needle in line, line
    assert snapshot(tree) == before
    assert not temp_files(tree) and not (tree / ".staging").exists()
    return line


@pytest.fixture(autouse=True)
def _no_full_errors(monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)


# Races: a lock per stage folder ----------------------------------------------------------------


def test_a_locked_stage_folder_is_refused_or_waited_for(tree: Path, capsys):
    held = FolderLock(lock_path(tree, "identify"), str(tree / "identify"))
    held.acquire(True, 0, print)
    try:
        line = assert_refused(capsys, "identify", tree, "lock=fail", "force=true",
                              needles=("identify", "in use by another run (pid", "lock=fail"))
        assert str(os.getpid()) in line
        line = assert_refused(capsys, "identify", tree, "lock_timeout=0.3", "force=true",
                              needles=("still in use by another run", "lock_timeout=0.3 s"))
        # A reader of identify's outputs (design) waits too: they are not swapped under it.
        assert_refused(capsys, "design", tree, "lock_timeout=0.2", "force=true",
                       needles=("identify", "lock_timeout=0.2 s"))
    finally:
        held.release()


def test_a_waiting_run_goes_on_when_the_lock_is_released(tree: Path, capsys):
    held = FolderLock(lock_path(tree, "identify"), str(tree / "identify"))
    held.acquire(True, 0, print)
    # Long enough for Hydra to compose the config first on a loaded machine (with 0.5 s, the
    # lock was sometimes gone before the run reached it, under parallel test workers).
    threading.Timer(3.0, held.release).start()
    code, out, err = in_process(capsys, "identify", tree, "force=true", "cache=false")
    assert code == 0 and not err, err
    assert "in use by another run" in out and "waiting up to 600 s" in out
    assert "identify: method=ls" in out
    assert verify_statuses(tree)[1][MODEL] == "ok"


def test_two_concurrent_runs_into_one_folder_never_interleave(tree: Path):
    """The race: two configs of one stage at once. The folder ends with one of them
    complete, its manifest describing exactly its outputs (verify passes for it)."""
    procs = [subprocess.Popen([sys.executable, "-m", "stages.identify", f"artifacts_dir={tree}",
                               *TINY, f"identify={m}", "cache=false"], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, PYTHONHASHSEED="0"))
             for m in ("tls", "ls")]
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    _, statuses = verify_statuses(tree)
    # design is stale (the model changed under it), identify itself is complete and sound.
    assert statuses[MODEL] == "ok" and "identify/manifest.json" not in statuses, statuses
    arrays, prov = load_npz(tree / MODEL)
    assert str(arrays["method"]) == prov["config"]["identify"]["method"]


# All-or-nothing outputs -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def evaluated_once(built: Path, tmp_path_factory) -> Path:
    """The built tree with evaluate's 21 outputs and report.md (built once per module)."""
    root = Path(shutil.copytree(built, tmp_path_factory.mktemp("evaluated") / "tree"))
    proc = stage("evaluate", root)
    assert proc.returncode == 0, proc.stderr
    return root


@pytest.fixture
def evaluated(evaluated_once: Path, tmp_path: Path) -> Path:
    """A private copy of the evaluated tree."""
    return Path(shutil.copytree(evaluated_once, tmp_path / "evaluated"))


def test_evaluate_failing_late_replaces_none_of_its_outputs(evaluated: Path, capsys, monkeypatch):
    """A failure after most outputs were written (disk full, a NaN found late) leaves every
    previous output, report.md at the root included."""
    from pipeline.errors import ArtifactError
    from stages._runner import StageRun

    real = StageRun.write_mcap

    def full_disk(self, rel, *args, **kwargs):
        if rel == "closed_loop.mcap":
            raise ArtifactError(self.path(rel), "cannot write: no space left on device")
        return real(self, rel, *args, **kwargs)

    monkeypatch.setattr(StageRun, "write_mcap", full_disk)
    n_before = len([p for p in snapshot(evaluated) if p.startswith("evaluate/")])
    assert n_before >= 21
    assert_refused(capsys, "evaluate", evaluated, "force=true", "cache=false",
                   "evaluate.windows_per_flight=5", needles=("closed_loop.mcap", "no space left"))
    assert verify_statuses(evaluated)[0] == 0


def test_ctrl_c_in_a_stage_is_one_line_exit_130_and_nothing_written(evaluated: Path, capsys,
                                                                    monkeypatch):
    from stages._runner import StageRun

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(StageRun, "save_figure", interrupted)
    line = assert_refused(capsys, "evaluate", evaluated, "force=true", "cache=false",
                          needles=("interrupted",), code=130)
    assert line.startswith("interrupted: ")


def test_a_kill_mid_swap_is_finished_by_the_next_run(evaluated: Path, capsys, monkeypatch):
    """Killed after the commit point (the journal), with the new evaluate folder in place but
    report.md not yet: the next run of any stage reading it (or of evaluate) rolls forward."""
    real = Staging._apply

    def killed_after_folder(self, root_files):
        new, live = self.dir / self.stage, self.root / self.stage
        os.rename(live, self.dir / f".old-{self.stage}")
        os.rename(new, live)
        raise SystemExit(137)  # as far as the tree can tell, a kill -9

    monkeypatch.setattr(Staging, "_apply", killed_after_folder)
    code, _, _ = in_process(capsys, "evaluate", evaluated, "force=true", "cache=false",
                            "evaluate.windows_per_flight=5")
    assert code == 137
    code, statuses = verify_statuses(evaluated)
    assert code == 1 and statuses["report.md"] == "incomplete"
    monkeypatch.setattr(Staging, "_apply", real)
    code, out, err = in_process(capsys, "evaluate", evaluated, "cache=false", "evaluate.windows_per_flight=5")
    assert code == 0, err
    assert "finished an interrupted commit" in out and "up to date" in out
    assert verify_statuses(evaluated)[0] == 0
    assert '"windows_per_flight": 5' in (evaluated / "report.md").read_text()  # the new run's report


def test_stale_staging_is_removed_on_the_next_run_even_a_failing_one(tree: Path, capsys):
    for name in ("design", "simulate"):  # its own, and another stage's killed run
        junk = tree / ".staging" / name / name
        junk.mkdir(parents=True)
        (junk / "out.npz").write_bytes(b"half of a killed run's output")
    truncate(tree / MODEL)
    status, out, err = in_process(capsys, "design", tree)
    assert "corrupt npz" in one_line(status, err)
    assert not (tree / ".staging").exists()
    assert "removed an unfinished run's staging folder" in out


# Accepted nonsense: schemas with dtype, shape and finiteness ---------------------------------------


@pytest.mark.parametrize(("rel", "reader", "change", "needle"), [
    (MODEL, "design", lambda a: a.update(A=a["A"].astype(complex)), "key 'A' has dtype complex128, expected real"),
    (MODEL, "design", lambda a: a.update(A=a["A"] > 0), "key 'A' has dtype bool, expected real"),
    (MODEL, "design", lambda a: a.update(A=a["A"].astype(str)), "key 'A' has dtype <U"),
    (MODEL, "design", lambda a: a.update(B=np.full_like(a["B"], np.nan)), "key 'B' is not finite"),
    (LQR, "evaluate", lambda a: a.update(K_lifted=np.full_like(a["K_lifted"], np.nan)),
     "key 'K_lifted' is not finite"),
    (LQR, "evaluate", lambda a: a.update(K_lifted=a["K_lifted"][:, :-1].copy()),
     "key 'K_lifted' has shape (4, 13), expected (4, p), but p = 14 in"),
    (SIM_NPZ, "lift", lambda a: a.update(x_ref=np.full_like(a["x_ref"], np.nan)), "key 'x_ref' is not finite"),
    (SIM_NPZ, "lift", lambda a: a.update(u=np.concatenate([a["u"], a["u"][:, -1:]], axis=1)),
     "key 'u' has shape (8, 401, 4), expected (K, N, 4), but N = 400 in key 't'"),
    (SIM_NPZ, "lift", lambda a: a.update(split=np.array(["train"] * 7 + ["validation"])),
     "key 'split' has value 'validation'; valid: train, test"),
    (SIM_NPZ, "lift", lambda a: a.update(params=json.dumps({"mass": 0.18})), "key 'params' has no 'dt' entry"),
    (SIM_NPZ, "lift", lambda a: a.update(params=json.dumps({"dt": -0.01})), "'dt' must be a finite number > 0"),
    (LIFTED, "identify", lambda a: a.update(traj=a["traj"].astype(float)), "key 'traj' has dtype float64, expected int"),
    (LIFTED, "identify", lambda a: a.update(lifting="[1, 2"), "key 'lifting' is not valid JSON"),
])
def test_schemas_refuse_what_a_stage_would_misuse(evaluated: Path, capsys, rel: str, reader: str,
                                                   change, needle: str):
    rewrite_npz(evaluated / rel, change)
    # Only the reader's own check is wanted: its other inputs must not be stale from the edit.
    assert_refused(capsys, reader, evaluated, "force=true", "cache=false", needles=(rel, needle))
    code, statuses = verify_statuses(evaluated)
    assert code == 1 and statuses[rel] == "corrupt", statuses


# Hangs: only regular files are opened -----------------------------------------------------------


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_an_input_that_is_not_a_regular_file(tree: Path, capsys, kind: str):
    (tree / MODEL).unlink()
    if kind == "fifo":
        os.mkfifo(tree / MODEL)
    else:
        (tree / MODEL).symlink_to("/dev/zero")
    what = "a FIFO" if kind == "fifo" else "a character device"
    assert_refused(capsys, "design", tree, needles=(MODEL, f"is {what}, not a regular file"))
    code, statuses = verify_statuses(tree)
    assert code == 1 and statuses[MODEL] == "corrupt"


# Tracebacks where one line was promised -------------------------------------------------------------


def test_a_flipped_bit_in_an_npy_header(tree: Path, capsys):
    """One bit in the header dict gives a tokenize/syntax error inside numpy."""
    path = tree / MODEL
    data = bytearray(path.read_bytes())
    at = data.index(b"{'descr'")
    data[at + 1] ^= 0x04  # the quote becomes '#': the rest of the header is a comment
    path.write_bytes(bytes(data))
    assert_refused(capsys, "design", tree, needles=(MODEL, "corrupt npz", "A.npy"))


@pytest.mark.parametrize("content", ["[]", '"text"', "42", "{", '{"fingerprint": 1}'])
def test_a_manifest_that_is_not_a_sound_object(tree: Path, capsys, content: str):
    (tree / "identify" / "manifest.json").write_text(content)
    code, statuses = verify_statuses(tree)
    assert code == 1 and statuses["identify/manifest.json"] == "corrupt"
    assert statuses[MODEL] == "incomplete"
    status, out, err = in_process(capsys, "identify", tree)  # reruns; no traceback
    assert status == 0 and not err, err
    statuses = verify_statuses(tree)[1]
    assert statuses[MODEL] == "ok" and "identify/manifest.json" not in statuses, statuses


@pytest.mark.parametrize(("override", "needle"), [
    ("seed=-1", "seed: must be >= 0"),
    ("artifacts_dir=${oc.env:KOOPMAN_QUAD_NO_SUCH_VARIABLE}", "artifacts_dir: "),
    ("simulate.dt=${simulate.nope}", "simulate.dt: "),
    ("lock=maybe", "lock: must be one of wait, fail"),
    ("lock_timeout=-1", "lock_timeout: must be a finite number of seconds >= 0"),
    ("memory_budget_gib=0", "memory_budget_gib: must be a finite number > 0"),
    ("artifacts_dir=''", "artifacts_dir: must not be empty"),
    ("simulate.dt=1e-9", "simulate would need about"),
    ("simulate.duration=1e9", "lower simulate.train.n_per_case, simulate.test.n_per_case, "
                              "simulate.duration, simulate.dt or raise memory_budget_gib"),
    ("simulate.train.n_per_case=100000000", "200000004 flights x 400 steps), over memory_budget_gib=8"),
    ("simulate.test.n_per_case=100000000", "400000004 flights x 400 steps"),
    ("+simulate.train.counts.helix=100000000", "lower simulate.train.n_per_case, simulate.train.counts, "),
    ("evaluate.windows_per_flight=1000000000", "evaluate would need about"),
    ("evaluate.windows_per_flight=1000000000", "lower simulate.train.n_per_case, simulate.test.n_per_case, "
                                               "simulate.duration, simulate.dt, lift.observables, "
                                               "evaluate.windows_per_flight, evaluate.horizons, "),
])
def test_config_values_that_used_to_give_tracebacks(tmp_path: Path, capsys, override: str, needle: str):
    root = tmp_path / "tree"
    status, _, err = in_process(capsys, "reproduce", root, override)
    assert needle in one_line(status, err)
    assert not root.exists()



def test_the_memory_guard_counts_what_the_stages_make(built: Path):
    """The guard counts the flights the simulate stage writes (the tiny mixture: 2 families x 1
    heading x 2 training flights, 2 x 2 x 1 held out), ``counts`` over ``n_per_case``, and
    evaluate's memory grows with the controllers flown and the windows per flight."""
    from omegaconf import OmegaConf

    from pipeline import resources

    def estimate(name: str, *overrides: str) -> resources.Estimate:
        with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
            cfg = compose("config", overrides=[*TINY, *overrides])
        found = resources.estimate(name, OmegaConf.to_container(cfg, resolve=True))
        assert found is not None
        return found

    written = len(load_npz(built / SIM_NPZ)[0]["split"])
    assert written == 8
    assert estimate("simulate").why == f"{written} flights x 400 steps"
    # lemniscate: 4 held-out flights at each of the 2 headings instead of 1.
    assert estimate("simulate", "+simulate.test.counts.lemniscate=4").why.startswith(f"{written + 6} flights")
    # The default flies three: koopman_lqr, pid, local_lqr (conf/config.yaml).
    one, three = estimate("evaluate", "controller=[pid]"), estimate("evaluate")
    assert one.why.endswith("the flights of 1 controller") and three.why.endswith("of 3 controllers")
    assert three.bytes > one.bytes
    assert estimate("evaluate", "evaluate.windows_per_flight=30").bytes > three.bytes
    # lift and identify hold only the training flights' snapshots: held-out flights add only
    # lift's loaded trajectories (40 float64 channels per step), nothing to identify.
    more_test = "+simulate.test.counts.lemniscate=100"
    assert estimate("identify", more_test).bytes == estimate("identify").bytes
    assert estimate("identify").why.startswith("4 training flights x 400 steps")
    added = estimate("lift", more_test).bytes - estimate("lift").bytes
    assert added == 2 * (100 - 1) * 401 * resources.TRAJECTORY_BYTES_PER_STEP  # 2 headings, 1 flight each before
    assert estimate("identify", "+simulate.train.counts.lemniscate=100").bytes > estimate("identify").bytes

def test_over_long_folder_names(tmp_path: Path, capsys):
    long = tmp_path / ("x" * 300) / "tree"
    status, _, err = in_process(capsys, "simulate", long)
    line = one_line(status, err)
    assert "artifacts_dir: folder name" in line and "over the file system's limit of 255" in line
    deep = tmp_path.joinpath(*["y" * 200] * 21)
    status, _, err = in_process(capsys, "simulate", deep)
    assert "artifacts_dir: path is" in one_line(status, err)
    status, _, err = in_process(capsys, "simulate", tmp_path / "ok", f"cache_dir={long}")
    assert "cache_dir: folder name" in one_line(status, err)


def test_cache_dir_that_cannot_be_written(tmp_path: Path, capsys):
    (tmp_path / "afile").write_text("x")
    status, _, err = in_process(capsys, "simulate", tmp_path / "tree", f"cache_dir={tmp_path / 'afile' / 'c'}")
    assert "cache_dir: " in one_line(status, err) and "is not a folder" in err
    assert not (tmp_path / "tree").exists()


def test_provenance_whose_inputs_leave_the_tree(tree: Path, capsys):
    path = tree / LQR
    arrays, prov = load_npz(path)
    prov["inputs"] = {"../../../etc/passwd": "0" * 64}
    save_npz(path, arrays, prov)
    assert_refused(capsys, "evaluate", tree, needles=(LQR, "leaves artifacts_dir"))


@pytest.mark.parametrize(("content", "needle"), [
    ("group,mean\n", "missing column"),
    ("horizon,group,mean,std\n150,position,abc,0.1\n", "not a number"),
    ("horizon,group,mean,std\nx,position,0.3,0.1\n", "not an integer"),
    ("\x00\x01\x02", "missing column"),
])
def test_malformed_csv_given_to_stages_report(evaluated: Path, tmp_path: Path, capsys, content: str,
                                              needle: str):
    (evaluated / "evaluate" / "nrmse.csv").write_text(content)
    out = tmp_path / "report.md"
    assert report_stage.main([str(evaluated), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nrmse.csv" in one_line(2, err) and needle in err
    assert not out.exists()


def test_stages_report_on_a_fifo(evaluated: Path, tmp_path: Path, capsys):
    (evaluated / "evaluate" / "hover_recovery.csv").unlink()
    os.mkfifo(evaluated / "evaluate" / "hover_recovery.csv")
    assert report_stage.main([str(evaluated), "--out", str(tmp_path / "r.md")]) == 2
    assert "is a FIFO, not a regular file" in one_line(2, capsys.readouterr().err)


# Interrupts and pipes (need a real process) --------------------------------------------------------


def test_closed_stdout_does_not_fail_a_successful_run(tree: Path):
    """`make reproduce | head -1`: the reader is gone before the stage prints."""
    proc = subprocess.Popen([sys.executable, "-m", "stages.design", f"artifacts_dir={tree}", *TINY,
                             "force=true", "cache=false"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=dict(os.environ, PYTHONHASHSEED="0"))
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0, err
    assert err == ""
    assert verify_statuses(tree)[0] == 0


def test_sigint_during_a_stage(tree: Path):
    """Ctrl-C while simulate runs: one line, exit 130, the previous outputs untouched."""
    before = snapshot(tree)
    proc = subprocess.Popen([sys.executable, "-m", "stages.simulate", f"artifacts_dir={tree}", *TINY,
                             "simulate.duration=60", "simulate.train.n_per_case=3", "cache=false"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (tree / ".staging" / "simulate").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out, err)
    assert len(err.splitlines()) == 1 and err.startswith("interrupted"), err
    assert snapshot(tree) == before and not (tree / ".staging").exists()


# One writer per tree ------------------------------------------------------------------------------


def test_a_second_run_into_a_held_folder_waits_or_is_refused(tree: Path, capsys):
    """A run holds its whole artifacts_dir from its first input to its stamp: another config into
    the same folder (another seed) waits for it or is refused, never mixed in."""
    held = FolderLock(lock_path(tree, TREE_LOCK), str(tree))
    held.acquire(True, 0, print)
    try:
        assert_refused(capsys, "design", tree, "lock=fail", "seed=1",
                       needles=(f"{tree}: in use by another run (pid {os.getpid()})", "lock=fail"))
        assert_refused(capsys, "reproduce", tree, "lock_timeout=0.3", "seed=1",
                       needles=(f"{tree}: still in use by another run", "lock_timeout=0.3 s"))
    finally:
        held.release()


# Writes through symlinks ---------------------------------------------------------------------------


def test_a_staging_folder_that_is_a_symlink_is_refused_and_its_target_kept(tree: Path, tmp_path: Path, capsys):
    victim = tmp_path / "victim"
    (victim / "simulate").mkdir(parents=True)
    (victim / "simulate" / "keep.txt").write_text("keep")
    (tree / ".staging").symlink_to(victim, target_is_directory=True)
    status, _, err = in_process(capsys, "simulate", tree, "force=true")
    line = one_line(status, err)
    assert f"{tree / '.staging'}: is a symlink" in line, line
    assert (victim / "simulate" / "keep.txt").read_text() == "keep"
    assert sorted(p.name for p in victim.rglob("*")) == ["keep.txt", "simulate"]


@pytest.mark.parametrize("where", [".locks/identify.lock", ".locks/artifacts_dir.lock", ".locks"])
def test_a_lock_that_is_a_symlink_is_refused_and_its_target_kept(tree: Path, tmp_path: Path, capsys, where: str):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "identify.lock").write_text("precious\n")
    link = tree / where
    if link.is_dir():
        shutil.rmtree(link)
    link.unlink(missing_ok=True)
    link.symlink_to(victim if where == ".locks" else victim / "identify.lock")
    status, _, err = in_process(capsys, "identify", tree, "force=true")
    line = one_line(status, err)
    assert str(link) in line and "symlink" in line, line
    assert sorted(os.listdir(victim)) == ["identify.lock"]
    assert (victim / "identify.lock").read_text() == "precious\n"


def test_a_shared_cache_with_planted_links_is_never_written_through(tree: Path, tmp_path: Path, capsys):
    """Another user of a shared cache links its event log, lock folder and stage folder to their
    files: the run still works (without those), and writes nothing there."""
    cache, victim = tmp_path / "cache", tmp_path / "victim"
    victim.mkdir()
    (victim / "log").write_text("theirs\n")
    cache.mkdir()
    (cache / "events.jsonl").symlink_to(victim / "log")
    (cache / ".locks").symlink_to(victim, target_is_directory=True)
    (cache / "design").symlink_to(victim, target_is_directory=True)
    status, out, err = in_process(capsys, "design", tree, "force=true", f"cache_dir={cache}")
    assert status == 0, err
    assert "Traceback" not in err and "events.jsonl" in err
    assert "not stored in the cache" in out
    assert sorted(os.listdir(victim)) == ["log"] and (victim / "log").read_text() == "theirs\n"
    assert verify_statuses(tree)[1][LQR] == "ok"


# Bounded reads -------------------------------------------------------------------------------------

# VmHWM, not ru_maxrss: the latter keeps the peak of the forked copy of pytest across exec.
PEAK_RSS = """
import sys
from pipeline import inspect
code = inspect.main(sys.argv[1:])
with open("/proc/self/status") as fh:
    print(next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:")) // 1024)
sys.exit(code)
"""


def peak_inspect(*args: str) -> tuple[subprocess.CompletedProcess, int]:
    """``pipeline.inspect args`` in its own process, and its peak resident memory (MiB)."""
    proc = subprocess.run([sys.executable, "-c", PEAK_RSS, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    return proc, int(proc.stdout.strip().splitlines()[-1])


def npz_bomb(path: Path, inflated: int) -> None:
    """An npz whose one deflated member inflates to ``inflated`` bytes of zeros."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf, zf.open("x.npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (inflated // 8,)})
        block = bytes(1 << 20)
        for _ in range(inflated >> 20):
            fh.write(block)


def mcap_bomb(path: Path, inflated: int) -> None:
    """An MCAP whose one zstd chunk declares and decompresses to ``inflated`` bytes."""
    import zstandard

    compressor = zstandard.ZstdCompressor().compressobj()
    block = bytes(1 << 20)
    data = b"".join(compressor.compress(block) for _ in range(inflated >> 20)) + compressor.flush()
    content = (struct.pack("<QQQI", 0, 0, inflated, 0) + struct.pack("<I", 4) + b"zstd"
               + struct.pack("<Q", len(data)) + data)
    header = struct.pack("<I", 0) + struct.pack("<I", 0)  # profile, library: empty strings
    magic = b"\x89MCAP0\r\n"
    path.write_bytes(magic + struct.pack("<BQ", 0x01, len(header)) + header
                     + struct.pack("<BQ", 0x06, len(content)) + content + magic)


@pytest.mark.parametrize(("name", "build"), [("bomb.npz", npz_bomb), ("bomb.mcap", mcap_bomb)])
@pytest.mark.parametrize("verify", [False, True])
def test_a_decompression_bomb_is_refused_before_it_is_inflated(tmp_path: Path, name: str, build, verify: bool):
    path = tmp_path / "tree" / "simulate" / name
    path.parent.mkdir(parents=True)
    build(path, 256 << 20)
    assert path.stat().st_size < 300_000
    proc, peak = peak_inspect(str(path), *(["--verify"] if verify else []))
    err = proc.stderr.strip()
    assert "Traceback" not in err
    assert "decompression bomb" in (err if not verify else proc.stdout), (proc.stdout, err)
    assert peak < 200, f"peak {peak} MiB"
    proc, peak = peak_inspect(str(path.parent.parent), *(["--verify"] if verify else []))
    assert proc.returncode == (1 if verify else 0) or "decompression bomb" in proc.stdout + proc.stderr
    assert peak < 200, f"peak {peak} MiB"


# Checked up front, one line each -------------------------------------------------------------------


@pytest.mark.parametrize(("override", "needle"), [
    ("simulate.test.n_per_case=0", "simulate.test.n_per_case: no test flights to evaluate on"),
    ("evaluate.hover_recovery.success_position=-1",
     "evaluate.hover_recovery.success_position: must be a distance > 0 (m), got -1"),
    ("evaluate.hover_recovery.success_attitude_deg=0",
     "evaluate.hover_recovery.success_attitude_deg: must be an angle > 0 (deg), got 0"),
])
def test_values_that_would_fail_late_or_score_nonsense_are_refused_up_front(tmp_path: Path, capsys,
                                                                           override: str, needle: str):
    root = tmp_path / "tree"
    status, _, err = in_process(capsys, "reproduce", root, override)
    assert needle in one_line(status, err)
    assert not root.exists()


def test_resolve_with_a_bad_interpolation_is_one_line(tmp_path: Path):
    proc = run("stages.simulate", "--cfg", "job", "--resolve", "seed=${nope}")
    assert error_line(proc) == "error: seed: Interpolation key 'nope' not found"


def test_a_full_stdout_is_one_line(tree: Path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "stages.design", f"artifacts_dir={tree}", *TINY, "force=true",
                               "cache=false"], cwd=REPO, stdout=full, stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, PYTHONHASHSEED="0"), timeout=300)
    line = error_line(proc)
    assert line == "error: stdout: cannot write: no space left on device", line
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "pipeline.inspect", str(tree)], cwd=REPO, stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=300)
    assert error_line(proc) == "error: stdout: cannot write: no space left on device"


def test_a_symlink_loop_in_a_verified_tree_is_reported(tree: Path):
    (tree / "design" / "loop.csv").symlink_to("loop.csv")
    (tree / "lift" / "loopdir").symlink_to(tree / "lift", target_is_directory=True)
    code, statuses = verify_statuses(tree)
    assert code == 1 and statuses["design/loop.csv"] == "corrupt", statuses


def test_float32_where_float64_is_promised(tree: Path, capsys):
    rewrite_npz(tree / MODEL, lambda arrays: arrays.update(A=arrays["A"].astype(np.float32)))
    assert_refused(capsys, "design", tree, "force=true",
                   needles=(MODEL, "key 'A' has dtype float32, expected float64"))


def test_a_provenance_naming_another_stage_is_refused(tree: Path, capsys):
    arrays, prov = load_npz(tree / MODEL)
    save_npz(tree / MODEL, arrays, dict(prov, stage="lift"))
    assert_refused(capsys, "design", tree, "force=true",
                   needles=(MODEL, "its provenance says stage 'lift' wrote it, not 'identify'"))
    code, statuses = verify_statuses(tree)
    assert code == 1 and statuses[MODEL] == "corrupt"


def test_report_labels_two_folders_of_one_name_apart(evaluated: Path, tmp_path: Path, capsys):
    a, b = tmp_path / "a" / "exp", tmp_path / "b" / "exp"
    shutil.copytree(evaluated, a)
    shutil.copytree(evaluated, b)
    nrmse = b / "evaluate" / "nrmse.csv"
    lines = nrmse.read_text().splitlines()
    column = lines[0].split(",").index("mean")
    marked = [",".join("77.77" if i == column else v for i, v in enumerate(line.split(","))) for line in lines[1:]]
    nrmse.write_text("\n".join([lines[0], *marked]) + "\n")
    out = tmp_path / "report.md"
    assert report_stage.main([str(a), str(b), "--out", str(out)]) == 0
    text = out.read_text()
    assert "a/exp" in text and "b/exp" in text
    # The first table that names them (the worlds line above it names them too).
    header = next(line for line in text.splitlines() if line.startswith("|") and "a/exp" in line)
    row = next(line for line in text.splitlines() if "77.77" in line)
    cells, names = [c.strip() for c in row.split("|")], [c.strip() for c in header.split("|")]
    assert "77.77" in cells[names.index("b/exp")] and "77.77" not in cells[names.index("a/exp")], (header, row)
    assert report_stage.column_labels([a, b]) == ["a/exp", "b/exp"]
    assert len(set(report_stage.column_labels([a, a]))) == 2


@pytest.mark.parametrize("damage", ["loose", "truncated"])
def test_verify_of_a_folder_of_loose_or_truncated_files_fails(built: Path, tmp_path: Path, damage: str):
    folder = tmp_path / "loose"
    folder.mkdir()
    data = (built / LQR).read_bytes()
    (folder / "lqr.npz").write_bytes(data if damage == "loose" else data[: len(data) // 2])
    (folder / "notes.txt").write_text("x")
    code, statuses = verify_statuses(folder)
    assert code == 1
    assert statuses["notes.txt"] == "incomplete"
    # A loose artifact lacks its inputs (or its stage's manifest); a truncated one is corrupt.
    assert statuses["lqr.npz"] == ("missing input" if damage == "loose" else "corrupt"), statuses
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run("pipeline.inspect", str(empty), "--verify").returncode == 1


def test_the_stale_input_hint_names_the_folder(tree: Path, capsys):
    (tree / MODEL).unlink()
    line = assert_refused(capsys, "design", tree, "force=true", needles=(MODEL,))
    assert f"`python -m stages.identify artifacts_dir={tree}`" in line, line


@pytest.mark.parametrize("module", ["stages.stress", "stages.lofo"])
def test_help_of_every_entry_point(module: str):
    proc = run(module, "--help")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout.startswith(f"python -m {module}: ")


def test_a_missing_launcher_says_how_to_install_it():
    proc = run("stages.reproduce", "-m", "hydra/launcher=no_such_launcher", "seed=0,1")
    line = error_line(proc)
    assert "hydra/launcher/no_such_launcher" in line and "requirements-sweep.lock" in line, line


@pytest.mark.parametrize(("where", "needle"), [("tree/simulate/cache", "cache_dir: "), ("tree", "cache_dir: ")])
def test_a_cache_inside_a_folder_a_run_replaces_is_refused(tmp_path: Path, capsys, where: str, needle: str):
    root = tmp_path / "tree"
    status, _, err = in_process(capsys, "simulate", root, f"cache_dir={tmp_path / where}")
    assert one_line(status, err).startswith(f"error: {needle}")
    assert not root.exists()
