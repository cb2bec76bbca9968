"""Markdown cells: fixed point where it resolves the value, significant figures where it does not."""

from __future__ import annotations

import math

from pipeline import tables


def test_small_values_keep_significant_figures():
    rows = [{"v": 1.6e-05}, {"v": 0.0053}, {"v": 0.0}, {"v": math.nan}, {"v": -2.5e-07}, {"v": 12.0}]
    cells = [line.split("|")[1].strip() for line in tables.to_markdown(rows, ["v"]).splitlines()[2:]]
    assert cells == ["1.6e-05", "0.0053", "0.0000", "nan", "-2.5e-07", "12.0000"]
    assert float(cells[0]) == 1.6e-05  # round-trips, nothing reads as zero that is not
