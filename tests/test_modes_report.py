"""Slow closed-loop modes (pipeline.modes) and the side-by-side report (stages.report)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline import modes, tables
from stages import report


def test_slow_modes_of_a_known_closed_loop():
    # Closed loop diag(1, 0.5, 0.99, 0.9) in a rotated basis for the last two coordinates: the
    # constant (index 0) is left out, the slowest is 0.99 on coordinates b and c.
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, c, -s], [0, 0, s, c]])
    closed = rot @ np.diag([1.0, 0.5, 0.99, 0.9]) @ rot.T
    B = np.array([[0.0], [1.0], [0.0], [0.0]])
    K = np.array([[0.0, 0.25, 0.0, 0.0]])  # moves a from 0.75 to 0.5
    A = closed + B @ K
    rows = modes.slow_modes(A, B, K, ["1", "a", "b", "c"], excluded=[0.99], constant_column=0)
    assert [r["modulus"] for r in rows] == sorted([0.99, 0.9, 0.5], reverse=True)
    first = rows[0]
    assert first["excluded"] and not rows[1]["excluded"]
    assert np.isclose(first["decay_steps"], -1 / np.log(0.99))
    assert first["observables"].startswith(f"b ({100 * c**2:.0f} %), c ({100 * s**2:.0f} %)")
    assert rows[2]["observables"].startswith("a (100 %)")
    assert set(rows[0]) == set(modes.SLOW_MODE_COLUMNS)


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
