"""The tiny end-to-end run twice from clean gives byte-identical artifacts (docs/reliability.md#artifacts)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

from test_stages import REPO, TINY


def _sha256_tree(root: Path) -> dict[str, str]:
    # Dot files are no artifacts (`verify` skips them too): locks, the no-op stamp.
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts)}


def test_two_clean_runs_write_identical_bytes(tmp_path: Path):
    """Every file (npz, MCAP, figures, tables, manifests, report) hashes the same.

    The runs differ in what must not matter: the folder, the working directory and the hash
    seed of str/bytes (set iteration order). They run side by side so that both see the same
    sources, which other work in a shared tree may change, and without the stage cache, which
    would hand the second run the first one's files.
    """
    roots = [tmp_path / "first", tmp_path / "second"]
    cwds = [REPO, tmp_path]
    runs = []
    for root, cwd, hash_seed in zip(roots, cwds, ("0", "1"), strict=True):
        env = dict(os.environ, PYTHONHASHSEED=hash_seed, PYTHONPATH=str(REPO))
        env.pop("HYDRA_FULL_ERROR", None)
        runs.append(subprocess.Popen(
            [sys.executable, "-m", "stages.reproduce", f"artifacts_dir={root}", *TINY, "cache=false"],
            cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for proc in runs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"{out}\n{err}"
    first, second = (_sha256_tree(root) for root in roots)
    assert first.keys() == second.keys()
    assert any(name.endswith(".mcap") for name in first) and "evaluate/manifest.json" in first
    differ = sorted(name for name in first if first[name] != second[name])
    assert not differ, f"differ between the runs: {differ}"
