"""The stage runner as a transaction: a picklable task function, locks, all-or-nothing outputs,
the content-addressed stage cache.

Most tests call the runner in-process (Hydra's compose API and the task function), which costs
no interpreter start-up; the few that need a second process say why.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from stages import reproduce, simulate
from test_bad_inputs import in_process
from test_stages import REPO, TINY


def config(root: Path, *overrides: str) -> DictConfig:
    """The composed config of a run into ``root`` with the tiny flights."""
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        return compose("config", overrides=[f"artifacts_dir={root}", *TINY, *overrides])


def test_the_task_function_pickles_and_runs_after_a_round_trip(tmp_path: Path):
    """Hydra's joblib and submitit launchers pickle the task function into other processes."""
    for entry in (simulate.main, reproduce.main):
        task = pickle.loads(pickle.dumps(entry.task))
        assert task.stages == entry.task.stages
    task = pickle.loads(pickle.dumps(simulate.main.task))
    task(config(tmp_path / "tree"))
    assert (tmp_path / "tree" / "simulate" / "trajectories.npz").is_file()
    assert (tmp_path / "tree" / "simulate" / "manifest.json").is_file()


# --------------------------------------------------------------------------------------------
# The content-addressed stage cache
# --------------------------------------------------------------------------------------------


def events(cache: Path) -> list[tuple[str, str]]:
    """(stage, outcome) of every run the cache logged, in order."""
    lines = (cache / "events.jsonl").read_text().splitlines()
    return [(e["stage"], e["outcome"]) for e in map(json.loads, lines)]


def tree_bytes(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and ".locks" not in p.parts}


def test_another_folder_restores_the_same_bytes_a_fresh_run_computes(tmp_path: Path, capsys):
    cache = tmp_path / "cache"
    first, second = tmp_path / "a", tmp_path / "a-folder-with-a-much-longer-name" / "tree"
    for root in (first, second):
        for name in ("simulate", "lift"):
            code, out, err = in_process(capsys, name, root, f"cache_dir={cache}")
            assert code == 0, err
    assert "lift: restored from cache (fingerprint " in out
    assert events(cache) == [("simulate", "executed"), ("lift", "executed"),
                             ("simulate", "restored"), ("lift", "restored")]
    # Restored by copy: no tree shares an inode with the cache, so writing a restored file in
    # place changes neither the cache entry nor the other tree.
    inode = (second / "lift" / "lifted.npz").stat().st_ino
    assert all(p.stat().st_ino != inode for p in (cache / "lift").rglob("lifted.npz"))
    before, entry = tree_bytes(first), tree_bytes(cache / "lift")
    with (second / "lift" / "lifted.npz").open("r+b") as fh:
        fh.seek(200)
        fh.write(b"\xff")
    assert tree_bytes(first) == before and tree_bytes(cache / "lift") == entry
    with (second / "lift" / "lifted.npz").open("r+b") as fh:  # put the byte back
        fh.seek(200)
        fh.write((first / "lift" / "lifted.npz").read_bytes()[200:201])
    fresh = tmp_path / "fresh"
    for name in ("simulate", "lift"):
        assert in_process(capsys, name, fresh, "cache=false", f"cache_dir={cache}")[0] == 0
    assert tree_bytes(fresh) == tree_bytes(second) == tree_bytes(first)
    assert len(events(cache)) == 4  # cache=false neither reads nor logs


def test_a_sweep_over_identify_runs_simulate_and_lift_once(tmp_path: Path, capsys):
    cache = tmp_path / "cache"
    for method in ("ls", "tls", "l1"):
        for name in ("simulate", "lift", "identify"):
            code, _, err = in_process(capsys, name, tmp_path / method, f"cache_dir={cache}",
                                      f"identify={method}")
            assert code == 0, err
    log = events(cache)
    executed = [stage for stage, outcome in log if outcome == "executed"]
    assert executed == ["simulate", "lift", "identify", "identify", "identify"]
    assert [s for s, o in log if o == "restored"] == ["simulate", "lift", "simulate", "lift"]


def test_a_damaged_cache_entry_is_recomputed_not_restored(tmp_path: Path, capsys):
    cache = tmp_path / "cache"
    assert in_process(capsys, "simulate", tmp_path / "a", f"cache_dir={cache}")[0] == 0
    # Someone edits the cached copy in place.
    [cached] = (cache / "simulate").rglob("trajectories.mcap")
    with cached.open("r+b") as fh:
        fh.seek(100)
        fh.write(b"\xff")
    code, out, _ = in_process(capsys, "simulate", tmp_path / "b", f"cache_dir={cache}")
    assert code == 0 and "restored" not in out
    assert events(cache)[-1] == ("simulate", "executed")
    assert in_process(capsys, "simulate", tmp_path / "c", f"cache_dir={cache}")[1].startswith(
        "simulate: restored from cache")
    assert tree_bytes(tmp_path / "b") == tree_bytes(tmp_path / "c")


def test_force_recomputes_and_replaces_the_entry(tmp_path: Path, capsys):
    cache = tmp_path / "cache"
    assert in_process(capsys, "simulate", tmp_path / "a", f"cache_dir={cache}")[0] == 0
    assert in_process(capsys, "simulate", tmp_path / "b", f"cache_dir={cache}", "force=true")[0] == 0
    assert events(cache) == [("simulate", "executed"), ("simulate", "executed")]
    entries = [p for p in (cache / "simulate").iterdir()]
    assert len(entries) == 1 and not entries[0].name.startswith(".")


def test_concurrent_jobs_needing_one_stage_compute_it_once(tmp_path: Path):
    """Two processes (as a joblib sweep would start) want the same simulate at the same time."""
    cache = tmp_path / "cache"
    procs = [subprocess.Popen([sys.executable, "-m", "stages.simulate", f"artifacts_dir={tmp_path / name}",
                               *TINY, f"cache_dir={cache}"], cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for name in ("job0", "job1")]
    outs = []
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        outs.append(out)
    assert sorted(outcome for _, outcome in events(cache)) == ["executed", "restored"]
    assert tree_bytes(tmp_path / "job0") == tree_bytes(tmp_path / "job1")


def test_a_restore_that_runs_out_of_space_keeps_the_entry(tmp_path: Path, capsys, monkeypatch):
    """The destination fills up while an entry is copied: one line, the entry stays whole."""
    import errno

    from stages import _store

    cache = tmp_path / "cache"
    assert in_process(capsys, "simulate", tmp_path / "a", f"cache_dir={cache}")[0] == 0
    entry = tree_bytes(cache / "simulate")
    real = _store.copy_file

    def full(src: Path, dst: Path) -> str:
        if ".staging" in dst.parts:
            raise _store.ArtifactError(dst, f"cannot write: {os.strerror(errno.ENOSPC).lower()}")
        return real(src, dst)

    monkeypatch.setattr(_store, "copy_file", full)
    code, _, err = in_process(capsys, "simulate", tmp_path / "b", f"cache_dir={cache}")
    assert code == 2 and "cannot restore from the cache: cannot write: no space left on device" in err
    assert len(err.strip().splitlines()) == 1
    assert tree_bytes(cache / "simulate") == entry
    assert not (tmp_path / "b" / "simulate").exists() and not (tmp_path / "b" / ".staging").exists()
