"""Stress setting: saturation counting, and the stress stage end to end on a tiny tree."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.controllers import CascadedPID
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.simulation import simulate
from pipeline.stress import LimitMonitor
from pipeline.trajectories import hover_reference

REPO = Path(__file__).resolve().parent.parent
PARAMS = QuadrotorParams()


class _Bang:
    """Motor 0 at its maximum, motor 1 at zero, the others at hover."""

    def reset(self, n: int) -> None:
        pass

    def __call__(self, x, ref):
        u = np.full((x.shape[0], 4), PARAMS.hover_thrust)
        u[:, 0], u[:, 1] = PARAMS.thrust_max, PARAMS.motor_thrust_min
        return u


def test_limit_monitor_counts_commands_on_a_limit():
    monitor = LimitMonitor(_Bang(), PARAMS)
    simulate(PARAMS, monitor, hover_reference(3, 5, 0.01, PARAMS), 0.01)
    assert monitor.commands == 3 * 5 * 4
    assert monitor.saturated_share == pytest.approx(0.5)
    hovering = LimitMonitor(CascadedPID(PARAMS, 0.01), PARAMS)
    simulate(PARAMS, hovering, hover_reference(2, 5, 0.01, PARAMS), 0.01, x0=np.tile(hover_state(), (2, 1)))
    assert hovering.saturated_share == 0.0


def _run(module: str, root: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONHASHSEED="0")
    return subprocess.run([sys.executable, "-m", f"stages.{module}", f"artifacts_dir={root}", "progress=false",
                           *overrides], cwd=REPO, capture_output=True, text=True, env=env, timeout=300)


def test_stress_stage_scores_every_controller_and_is_deterministic(tmp_path: Path):
    tiny = ["simulate.train.families=[helix]", "simulate.train.yaw_modes=[zero]", "simulate.train.n_per_case=2",
            "simulate.test.families=[helix]", "simulate.test.yaw_modes=[zero]", "simulate.test.n_per_case=1",
            "simulate.duration=3.0"]
    for stage in ("simulate", "lift", "identify", "design"):
        proc = _run(stage, tmp_path, *tiny)
        assert proc.returncode == 0, proc.stderr
    stress = ["stress.fast.n_flights=2", "stress.fast.duration=1.0", "stress.fast.score_after=0.2",
              "stress.hover.n_trials=3", "stress.hover.duration=1.0", "controller=[koopman_mpc,pid]"]
    proc = _run("stress", tmp_path, *stress)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "stress/hover.csv") as f:
        hover = list(csv.DictReader(f))
    assert [r["controller"] for r in hover] == ["koopman_mpc", "pid"]
    assert all(0.0 <= float(r["saturated_share"]) <= 1.0 for r in hover)
    with open(tmp_path / "stress/fast.csv") as f:
        assert {r["group"] for r in csv.DictReader(f)} == {"position", "velocity", "euler", "angular_velocity"}
    stats = json.loads((tmp_path / "stress/stats.json").read_text())
    assert set(stats) == {"koopman_mpc"} and stats["koopman_mpc"]["hover"]["steps"] == 3 * 100
    first = {p.name: p.read_bytes() for p in (tmp_path / "stress").iterdir() if p.is_file()}
    proc = _run("stress", tmp_path, *stress, "force=true")
    assert proc.returncode == 0, proc.stderr
    assert {p.name: p.read_bytes() for p in (tmp_path / "stress").iterdir() if p.is_file()} == first
    bad = _run("stress", tmp_path, *stress, "stress.fast.ranges.radius=[2,1]")
    assert bad.returncode == 2 and "stress.fast" in bad.stderr and "Traceback" not in bad.stderr
