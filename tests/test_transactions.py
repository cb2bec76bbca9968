"""The stage runner as a transaction: a picklable task function, locks, all-or-nothing outputs,
the content-addressed stage cache.

Most tests call the runner in-process (Hydra's compose API and the task function), which costs
no interpreter start-up; the few that need a second process say why.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from stages import reproduce, simulate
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
