"""``make reproduce``'s launcher (stages.launch): experiments forked from one set of imports write
the same bytes as ``stages.reproduce`` in a process of its own, say which experiment said what,
skip an up-to-date experiment without starting it, and pass a stage's failure on."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from test_determinism import _sha256_tree
from test_stages import REPO, TINY


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONHASHSEED="0", PYTHONPATH=str(REPO))
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _launch(parent: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "stages.launch", "--artifacts", str(parent), "--foreground", "improved",
         "helix", "improved", "--", *TINY, "cache=false", *extra],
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
