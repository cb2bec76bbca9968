"""The no-op fast path of ``stages.reproduce`` (stages._stamp): it may only skip the full check
when nothing it depends on has changed, and any change must reach the full check, which reruns
exactly the stages affected."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from stages import _stamp
from tests.test_stages import TINY

REPO = Path(__file__).resolve().parent.parent
STAGES = ("simulate", "lift", "identify", "design", "evaluate")


def copy_sources(dest: Path) -> Path:
    for folder in _stamp.SOURCE_FOLDERS:
        shutil.copytree(REPO / folder, dest / folder, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def test_signature_follows_sources_config_files_overrides_and_artifacts(tmp_path: Path):
    root = copy_sources(tmp_path / "repo")
    artifacts = tmp_path / "artifacts"
    (artifacts / "lift").mkdir(parents=True)
    (artifacts / "lift" / "lifted.npz").write_bytes(b"x" * 100)
    argv = [f"artifacts_dir={artifacts}", "experiment=paper"]
    base = _stamp.signature(argv, root)
    assert base is not None and base == _stamp.signature(argv, root)
    # Locks and the stamp itself are no artifacts: touching them changes nothing.
    (artifacts / ".locks").mkdir()
    (artifacts / ".locks" / "lift.lock").write_text("")
    (artifacts / _stamp.STAMP_NAME).write_text("{}")
    assert _stamp.signature(argv, root) == base

    def changed(action) -> bool:
        before = _stamp.signature(argv, root)
        action()
        return _stamp.signature(argv, root) != before

    conf = root / "conf" / "identify" / "common.yaml"
    assert changed(lambda: conf.write_text(conf.read_text().replace("1.0e-10", "1.0e-09")))
    plots = root / "pipeline" / "plots.py"
    assert changed(lambda: plots.write_text(plots.read_text() + "# a comment\n"))
    assert changed(lambda: (root / "pipeline" / "new_module.py").write_text(""))
    lifted = artifacts / "lift" / "lifted.npz"
    stat = lifted.stat()

    def corrupt_keeping_size_and_times() -> None:
        lifted.write_bytes(b"y" * 100)
        os.utime(lifted, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # the ctime still moves

    assert changed(corrupt_keeping_size_and_times)
    assert changed(lambda: (artifacts / "lift" / "stray.txt").write_text(""))
    assert changed(lambda: lifted.unlink())
    assert _stamp.signature([*argv, "identify.rtol=1e-9"], root) != _stamp.signature(argv, root)
    # Where the fast path does not apply, there is no signature (the full check runs).
    for extra in (["force=true"], ["-m"], ["--help"], ["hydra.verbose=true"]):
        assert _stamp.signature([*argv, *extra], root) is None
    assert _stamp.signature(["experiment=paper"], root) is None  # no explicit artifacts_dir
    (artifacts / ".staging").mkdir()  # an interrupted stage to roll forward or clean up
    assert _stamp.signature(argv, root) is None


def test_a_stamp_is_honoured_only_while_the_signature_holds(tmp_path: Path, capsys):
    root = copy_sources(tmp_path / "repo")
    artifacts = tmp_path / "artifacts"
    (artifacts / "evaluate").mkdir(parents=True)
    out = artifacts / "evaluate" / "nrmse.csv"
    out.write_text("a,b\n")  # written this very moment: write() must wait for the clock to move
    argv = [f"artifacts_dir={artifacts}"]
    assert not _stamp.up_to_date(argv, root)  # no stamp yet
    _stamp.write(argv, ["evaluate: up to date (x)"], root)
    stamp = json.loads((artifacts / _stamp.STAMP_NAME).read_text())
    written = (artifacts / _stamp.STAMP_NAME).stat().st_mtime_ns
    assert all(s[1] < written for s in stamp["signature"]["artifacts"].values())
    capsys.readouterr()
    assert _stamp.up_to_date(argv, root)
    assert capsys.readouterr().out == "evaluate: up to date (x)\n"
    out.write_text("a,c\n")
    assert not _stamp.up_to_date(argv, root)
    assert capsys.readouterr().out == ""


def reproduce(repo: Path, root: Path, *extra: str, importtime: bool = False) -> subprocess.CompletedProcess:
    """``python -m stages.reproduce`` of the sources in ``repo`` (``-m`` puts them first on the path)."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    env.pop("HYDRA_FULL_ERROR", None)
    flags = ["-X", "importtime"] if importtime else []
    proc = subprocess.run([sys.executable, *flags, "-m", "stages.reproduce", f"artifacts_dir={root}", *TINY,
                           "cache=false", "controller=[pid]", *extra], cwd=repo, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc


def statuses(stdout: str) -> dict[str, str]:
    return {line.split(":")[0]: ("cached" if "up to date" in line else "ran")
            for line in stdout.splitlines() if line.split(":")[0] in STAGES}


def ran(*stages: str) -> dict[str, str]:
    return {s: "ran" if s in stages else "cached" for s in STAGES}


def test_no_op_skips_the_imports_and_changes_rerun_exactly_the_stages_affected(tmp_path: Path):
    repo = copy_sources(tmp_path / "repo")
    root = tmp_path / "tree"
    reproduce(repo, root)
    assert (root / _stamp.STAMP_NAME).is_file()
    fast = reproduce(repo, root, importtime=True)
    assert statuses(fast.stdout) == ran()
    assert "hydra" not in fast.stderr and "torch" not in fast.stderr  # -X importtime lists imports
    # A deleted output: only its stage reruns.
    (root / "evaluate" / "nrmse.csv").unlink()
    assert statuses(reproduce(repo, root).stdout) == ran("evaluate")
    # A corrupted output with its size and times put back: the ctime gives it away; the design
    # reruns, writes the same bytes, and so evaluate stays up to date.
    lqr = root / "design" / "lqr.npz"
    stat, data = lqr.stat(), bytearray(lqr.read_bytes())
    data[len(data) // 2] ^= 0xFF
    lqr.write_bytes(bytes(data))
    os.utime(lqr, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert statuses(reproduce(repo, root).stdout) == ran("design")
    # A comment in the plotting code: only the stages that draw.
    plots = repo / "pipeline" / "plots.py"
    plots.write_text(plots.read_text() + "# a comment\n")
    assert statuses(reproduce(repo, root).stdout) == ran("design", "evaluate")
    # A config file's value: its stage and those downstream.
    common = repo / "conf" / "identify" / "common.yaml"
    common.write_text(common.read_text().replace("rtol: 1.0e-10", "rtol: 1.0e-9"))
    assert statuses(reproduce(repo, root).stdout) == ran("identify", "design", "evaluate")
    # (Overrides on the command line: tests/test_stages.py, whose second run takes this fast path.)
    again = reproduce(repo, root, importtime=True)
    assert statuses(again.stdout) == ran() and "hydra" not in again.stderr


@pytest.mark.parametrize("argv", [["force=true"], ["--help"]])
def test_the_fast_path_never_answers_force_or_flags(tmp_path: Path, argv: list[str]):
    assert not _stamp.up_to_date([f"artifacts_dir={tmp_path}", *argv])


def test_a_stamp_is_not_believed_while_a_run_holds_the_folder_nor_written_through_a_link(tmp_path: Path, capsys):
    from stages._store import TREE_LOCK, FolderLock, lock_path

    root = copy_sources(tmp_path / "repo")
    artifacts = tmp_path / "artifacts"
    (artifacts / "evaluate").mkdir(parents=True)
    (artifacts / "evaluate" / "nrmse.csv").write_text("a,b\n")
    argv = [f"artifacts_dir={artifacts}"]
    # A planted link at the stamp's temporary name is replaced, its target left alone.
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    (artifacts / (_stamp.STAMP_NAME + ".tmp")).symlink_to(victim)
    _stamp.write(argv, ["evaluate: up to date (x)"], root)
    assert victim.read_text() == "keep"
    assert _stamp.up_to_date(argv, root)
    held = FolderLock(lock_path(artifacts, TREE_LOCK), str(artifacts))
    held.acquire(True, 0, print)
    try:
        capsys.readouterr()
        assert not _stamp.up_to_date(argv, root)  # the run holding it may change everything
        assert capsys.readouterr().out == ""
    finally:
        held.release()
    assert _stamp.up_to_date(argv, root)
