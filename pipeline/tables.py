"""Result tables as CSV, Markdown and LaTeX, and the paper's published numbers to set beside ours."""

from __future__ import annotations

import csv
import io
import math
from typing import Any, Mapping, Sequence

#: Table II of the paper: average NRMSE (%) mean and std per state group, and its Mean row.
PAPER_NRMSE: dict[str, tuple[float, float]] = {
    "position": (3.2529, 2.3216),
    "velocity": (4.8129, 3.8608),
    "euler": (2.4398, 2.4263),
    "angular_velocity": (7.8525, 6.6367),
    "mean": (4.5895, 3.8114),
}


def _cell(value: Any, digits: int) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        # A tracking RMS of 2e-5 m must not read as 0.0000: below the fixed-point resolution the
        # cell keeps ``digits`` significant figures instead.
        if value != 0.0 and abs(value) < 0.5 * 10.0 ** -digits:
            return f"{value:.{digits}g}"
        return f"{value:.{digits}f}"
    return str(value)


def to_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """Rows as CSV text with a header; floats written with ``repr`` precision."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([repr(row[c]) if isinstance(row[c], float) else row[c] for c in columns])
    return out.getvalue()


def to_markdown(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], digits: int = 4) -> str:
    """Rows as a GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(row[c], digits) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def to_latex(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], digits: int = 4,
             caption: str = "") -> str:
    """Rows as a booktabs LaTeX table."""
    esc = lambda s: str(s).replace("_", r"\_").replace("%", r"\%")  # noqa: E731
    lines = [r"\begin{table}[]", r"\centering"]
    if caption:
        lines.append(rf"\caption{{{esc(caption)}}}")
    lines += [r"\begin{tabular}{" + "l" * len(columns) + "}", r"\toprule",
              " & ".join(esc(c) for c in columns) + r" \\", r"\midrule"]
    lines += [" & ".join(esc(_cell(row[c], digits)) for c in columns) + r" \\" for row in rows]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"
