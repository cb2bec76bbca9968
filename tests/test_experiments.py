"""The README's headline claims, on the full-size experiments (slow: `make test-slow`)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def reproduce(root: Path, experiment: str) -> Path:
    out = root / experiment
    env = dict(os.environ, PYTHONHASHSEED="0")
    proc = subprocess.run([sys.executable, "-m", "stages.reproduce", f"experiment={experiment}",
                           f"artifacts_dir={out}"], cwd=REPO, capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_improved_flies_the_whole_envelope(tmp_path: Path):
    """docs/stages/simulate.md: 80 held-out flights of 4 families x 4 heading modes."""
    out = reproduce(tmp_path, "improved")
    table = rows(out / "evaluate/nrmse.csv")
    overall = {r["group"]: r for r in table if int(r["horizon"]) == 150}
    assert int(overall["mean"]["n_flights"]) == 80
    # The bilinear predictor (docs/stages/identify.md): 0.025 % and 0.25 % when measured.
    assert float(overall["mean"]["ci_high"]) < 0.1 and float(overall["position"]["mean"]) < 0.05
    assert float(next(r for r in table if int(r["horizon"]) == 500 and r["group"] == "mean")["ci_high"]) < 1.0
    # The targets: every family and every heading mode under 5 % at H = 150, 20 % at H = 500.
    for scope in ("family", "yaw_mode"):
        for r in rows(out / f"evaluate/nrmse_by_{scope}.csv"):
            assert int(r["n_flights"]) == 20
            if r["group"] == "mean":
                assert float(r["mean"]) <= (5.0 if int(r["horizon"]) == 150 else 20.0), r
    heading = {r["yaw_mode"]: float(r["mean"]) for r in rows(out / "evaluate/nrmse_by_yaw_mode.csv")
               if int(r["horizon"]) == 150 and r["group"] == "mean"}
    # The symmetric lifting: a constant heading is no harder than heading zero.
    assert heading["constant"] <= heading["zero"]
    hover = {r["controller"]: r for r in rows(out / "evaluate/hover_recovery.csv")}
    assert float(hover["koopman_lqr"]["success_rate"]) == 1.0
    closed = [r for r in rows(out / "evaluate/closed_loop.csv") if r["controller"] == "koopman_lqr"]
    assert all(int(r["n_diverged"]) == 0 for r in closed)


@pytest.mark.slow
def test_helix_experiment_beats_table_ii_on_20_held_out_helices(tmp_path: Path):
    """docs/experiments.md: every group at most half the paper's row, the mean at most 1.5 % at
    H = 150 and 5 % at H = 500; its Koopman-LQR flies every helix and recovers hover."""
    out = reproduce(tmp_path, "helix")
    table = rows(out / "evaluate/nrmse.csv")
    overall = {r["group"]: r for r in table if int(r["horizon"]) == 150}
    assert int(overall["mean"]["n_flights"]) == 20
    assert float(overall["mean"]["ci_high"]) < 1.6 and float(overall["mean"]["mean"]) <= 1.5
    for group, r in overall.items():
        assert float(r["mean"]) <= 0.5 * float(r["paper_mean"]), r
    assert float(next(r for r in table if int(r["horizon"]) == 500 and r["group"] == "mean")["mean"]) <= 5.0
    hover = {r["controller"]: r for r in rows(out / "evaluate/hover_recovery.csv")}
    assert float(hover["koopman_lqr"]["success_rate"]) >= 0.95
    closed = [r for r in rows(out / "evaluate/closed_loop.csv") if r["controller"] == "koopman_lqr"]
    assert all(int(r["n_diverged"]) == 0 for r in closed)


@pytest.mark.slow
def test_paper_protocol_model_is_not_controllable(tmp_path: Path):
    """Without excitation the lifted model has marginal modes that no input reaches."""
    import json

    import numpy as np

    out = reproduce(tmp_path, "paper")
    report = json.loads(str(np.load(out / "design/lqr.npz")["report"]))
    assert report["uncontrollable"] == "exclude" and len(report["excluded_modes"]) >= 1
    hover = {r["controller"]: r for r in rows(out / "evaluate/hover_recovery.csv")}
    assert float(hover["koopman_lqr"]["success_rate"]) < 0.5
