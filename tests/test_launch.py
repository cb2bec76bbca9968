"""``make reproduce``'s launcher (stages.launch): experiments forked from one set of imports write
the same bytes as ``stages.reproduce`` in a process of its own, say which experiment said what,
skip an up-to-date experiment without starting it, and pass a stage's failure on."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_determinism import _sha256_tree
from test_stages import REPO, TINY


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONHASHSEED="0", PYTHONPATH=str(REPO))
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _launch(parent: Path, *extra: str, nice: int = 10) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "stages.launch", "--artifacts", str(parent), "--foreground", "improved",
         "--nice", str(nice), "helix", "improved", "--", *TINY, "cache=false", *extra],
        cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_forked_experiments_match_their_own_processes(tmp_path: Path):
    parent, alone = tmp_path / "launched", tmp_path / "alone"
    launched = _launch(parent)
    direct = subprocess.Popen(
        [sys.executable, "-m", "stages.reproduce", "experiment=improved", f"artifacts_dir={alone}", *TINY,
         "cache=false"], cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = launched.communicate(timeout=300)
    assert launched.returncode == 0, f"{out}\n{err}"
    d_out, d_err = direct.communicate(timeout=300)
    assert direct.returncode == 0, f"{d_out}\n{d_err}"

    ours, theirs = _sha256_tree(parent / "improved"), _sha256_tree(alone)
    assert ours.keys() == theirs.keys() and "evaluate/manifest.json" in ours
    assert [name for name in ours if ours[name] != theirs[name]] == []
    assert (parent / "helix" / "evaluate" / "manifest.json").is_file()

    lines = out.splitlines()
    # The background experiment's lines (stdout and stderr) carry its name; the foreground's not.
    helix = [line for line in lines if line.startswith("[helix] ")]
    assert {line.split()[1] for line in helix} >= {"simulate:", "lift:", "identify:", "design:", "evaluate:"}
    assert all(f"{parent / 'helix'}" in line for line in helix if " in " in line and "->" in line)
    fore = [line for line in lines if not line.startswith("[")]
    assert [line.split()[0] for line in fore if "->" in line] == \
        ["simulate:", "lift:", "identify:", "design:", "evaluate:"]
    assert all(str(parent / "improved") in line for line in fore if "->" in line)

    # Nothing changed: both answer from their stamps, and nothing is forked or imported.
    again = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "stages.launch", "--artifacts", str(parent), "--foreground",
         "improved", "helix", "improved", "--", *TINY, "cache=false"],
        cwd=REPO, env=_env(), capture_output=True, text=True, timeout=60)
    assert again.returncode == 0, again.stderr
    statuses = [line for line in again.stdout.splitlines() if "up to date" in line]
    assert len(statuses) == 10 and sum(line.startswith("[helix] ") for line in statuses) == 5
    imported = {line.split("|")[-1].strip() for line in again.stderr.splitlines() if "|" in line}
    assert not imported & {"torch", "numpy", "matplotlib", "hydra"}


def test_a_failing_experiment_fails_the_launch(tmp_path: Path):
    """A user error in one experiment is its one line (prefixed) and the launcher's exit status 2."""
    proc = _launch(tmp_path, "evaluate.n_bootstrap=0")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, f"{out}\n{err}"
    assert any(line.startswith("[helix] error: evaluate.n_bootstrap") for line in out.splitlines()), out
    assert any(line.startswith("error: evaluate.n_bootstrap") for line in err.splitlines()), err
    assert "Traceback" not in out + err
    # The launcher names each experiment that failed.
    assert "error: experiment helix failed (exit status 2)" in err
    assert "error: experiment improved failed (exit status 2)" in err


#: The lightest experiments that still run every stage (the launcher is under test).
LIGHT = ["evaluate.figures=false", "evaluate.mcap=false", "simulate.mcap=false", "controller=[koopman_lqr]",
         "simulate.duration=2.0"]
#: A simulate long enough to be caught by a signal (both experiments at normal priority).
SLOW = ["simulate.duration=200", "simulate.train.n_per_case=3", "seed=1"]


def _ours(marker: str) -> list[int]:
    """Pids of live processes whose command line holds ``marker`` (the launcher and its forks)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as fh:
                    if marker.encode() not in fh.read():
                        continue
                with open(f"/proc/{entry}/stat") as fh:
                    if fh.read().rsplit(")", 1)[1].split()[0] != "Z":
                        pids.append(int(entry))
            except OSError:
                continue
    return pids


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        found.append(int(entry))
            except OSError:
                continue
    return sorted(found)


def _wait_for(condition, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def launched_once(tmp_path_factory) -> Path:
    """Both experiments built once (light), the previous outputs of the signal tests."""
    parent = tmp_path_factory.mktemp("launched") / "launched"
    proc = _launch(parent, *LIGHT)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return parent


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_launcher_stops_every_experiment_and_keeps_previous_outputs(
        launched_once: Path, tmp_path: Path, signum):
    parent = Path(shutil.copytree(launched_once, tmp_path / "launched"))
    before = {name: _sha256_tree(parent / name) for name in ("helix", "improved")}
    # Another seed: every stage reruns; the signal comes while both experiments simulate.
    proc = _launch(parent, *LIGHT, *SLOW, nice=0)
    _wait_for(lambda: all((parent / n / ".staging" / "simulate").exists() for n in ("helix", "improved")), 300)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, f"{out}\n{err}"
    assert "Traceback" not in out + err
    word = "terminated" if signum == signal.SIGTERM else "interrupted"
    assert err.splitlines()[-1].startswith(f"{word}: 2 experiment(s) stopped"), err
    assert "helix: stopped" in err and "improved: stopped" in err
    assert not _ours(str(parent))  # no experiment left running
    for name in ("helix", "improved"):
        assert _sha256_tree(parent / name) == before[name]
        assert not (parent / name / ".staging").exists()


def test_a_killed_experiment_is_named(tmp_path: Path):
    parent = tmp_path / "launched"
    proc = _launch(parent, *LIGHT, *SLOW, nice=0)
    _wait_for(lambda: (parent / "helix" / ".staging" / "simulate").exists(), 300)
    children = _children(proc.pid)
    assert len(children) == 2, children
    os.kill(children[0], signal.SIGKILL)  # helix: the background experiment, forked first
    _wait_for(lambda: children[0] not in _ours(str(parent)))  # dead (a zombie until waited for)
    proc.send_signal(signal.SIGTERM)  # (not to wait for improved's slow simulate)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, f"{out}\n{err}"
    assert "error: experiment helix was killed by SIGKILL" in err, err
    assert "improved: stopped" in err
