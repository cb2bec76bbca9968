"""The slow closed-loop mode table (pipeline.lqr_control.describe_modes) and the side-by-side report (stages.report)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import pytest

from pipeline import tables
from pipeline.lqr_control import describe_modes
from stages import report


def test_mode_table_of_a_known_closed_loop():
    # Closed loop diag(0.5, 0.99, 0.9) in a rotated basis for the last two coordinates; 0.99 is
    # flagged as excluded. One table: physical components and observables of each mode.
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    closed = rot @ np.diag([0.5, 0.99, 0.9]) @ rot.T
    lam, V = np.linalg.eig(closed)
    G = np.zeros((12, 3))
    G[0, 0] = G[8, 1] = G[11, 2] = 1.0  # a -> p_x, b -> yaw, c -> omega_z
    rows = describe_modes(lam, G @ V, 0.01, 5, lifted=V, lifted_names=["a", "b", "c"], excluded=[0.99])
    assert [r["magnitude"] for r in rows] == pytest.approx([0.99, 0.9, 0.5])
    first = rows[0]
    assert first["excluded"] and not rows[1]["excluded"]
    assert first["time_constant_s"] == pytest.approx(-0.01 / np.log(0.99))
    assert first["observables"] == f"b {c**2:.0%}, c {s**2:.0%}"
    assert first["acts_on"] == f"yaw {c**2:.0%}"  # until 80 % of the eigenvector
    assert rows[2]["observables"] == "a 100%" and rows[2]["acts_on"] == "p_x 100%"
    assert list(rows[0]) == ["magnitude", "time_constant_s", "frequency_rad_s", "excluded", "acts_on", "observables"]


def write_experiment(root: Path, rms: str, n_diverged: int) -> Path:
    (root / "evaluate").mkdir(parents=True)
    (root / "evaluate" / "nrmse.csv").write_text(tables.to_csv(
        [{"group": "mean", "mean": 1.0, "std": 0.5, "horizon": 150}], ["group", "mean", "std", "horizon"]))
    (root / "evaluate" / "closed_loop.csv").write_text(
        "controller,group,rms_mean,rms_max,n_flights,n_diverged\n"
        f"koopman_lqr,position,{rms},{rms},3,{n_diverged}\n")
    (root / "evaluate" / "hover_recovery.csv").write_text(
        "controller,n_trials,success_rate,n_diverged\nkoopman_lqr,10,1.0,0\n")
    return root


def test_report_says_diverged_where_no_flight_was_scored(tmp_path: Path):
    paper = write_experiment(tmp_path / "paper", "nan", 3)
    ours = write_experiment(tmp_path / "ours", "0.042", 1)
    text = report.build([paper, ours], tmp_path / "report.md")
    assert "| paper | koopman_lqr | position | diverged 3/3 | 3 |" in text
    assert "| ours | koopman_lqr | position | 0.0420 | 1 |" in text
    assert "nan" not in text
