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
    assert "| paper | ideal | koopman_lqr | position | diverged 3/3 | 3 |" in text
    assert "| ours | ideal | koopman_lqr | position | 0.0420 | 1 |" in text
    assert "nan" not in text


def test_report_names_each_world_and_shows_its_wind_levels(tmp_path: Path):
    ideal = write_experiment(tmp_path / "improved", "0.01", 0)
    real = write_experiment(tmp_path / "realistic", "0.2", 0)
    (real / "report.md").write_text("# x\n\nWorld: `realistic` (docs/world.md): ...\n")
    (real / "evaluate" / "wind_levels.csv").write_text(
        "controller,wind_force,n_trials,n_diverged,position_rms,steady_offset\nkoopman_lqr,1.0,20,2,0.3,0.25\n")
    text = report.build([ideal, real], tmp_path / "report.md")
    assert "`improved` in `ideal`, `realistic` in `realistic`" in text
    assert "| realistic | realistic | koopman_lqr | position | 0.2000 | 0 |" in text
    assert "| realistic | koopman_lqr | 1.0 | 20 | 2 | 0.3 | 0.25 |" in text
    assert "payload" not in text
