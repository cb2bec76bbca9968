"""A finished sweep as one table: rows of job overrides beside their results, grouped statistics, figures.

Pure functions over plain rows (``dict`` of column -> value); ``stages.summary`` reads the
artifacts and writes the files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from pipeline.errors import ConfigError


def parse_value(text: str) -> Any:
    """An override's value as a number when it reads as one (``"0.5"`` -> 0.5, ``"3"`` -> 3), else the text."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def override_values(overrides: Sequence[str]) -> dict[str, Any]:
    """``["identify.method=ls", "seed=0"]`` -> ``{"identify.method": "ls", "seed": 0}`` (``+``/``~`` dropped)."""
    values = {}
    for line in overrides:
        key, sep, value = line.partition("=")
        if not sep:
            raise ValueError(f"not a key=value override: {line!r}")
        values[key.lstrip("+~")] = parse_value(value)
    return values


def group_stats(rows: Sequence[Mapping[str, Any]], metric: str, against: str,
                by: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Statistics of ``metric`` over the rows that share ``by`` values and an ``against`` value.

    Every key not in ``by`` or ``against`` (seeds, say) is what the statistics run over.

    Returns
    -------
    list of dict
        One per (``by`` values, ``against`` value), sorted: the ``by`` keys and ``against``, then
        ``n`` (rows with a finite value), ``n_nonfinite``, ``mean``, ``std`` (ddof 1; NaN for
        n < 2), ``min``, ``max`` (NaN where n = 0).

    Raises
    ------
    ConfigError
        ``metric``, ``against`` or a ``by`` key is not a column (key ``--metric``, ``--against``, ``--by``).
    """
    columns = set().union(*(row.keys() for row in rows)) if rows else set()
    for flag, names in (("--metric", [metric]), ("--against", [against]), ("--by", list(by))):
        unknown = [n for n in names if n not in columns]
        if unknown:
            raise ConfigError(flag, f"no column {unknown[0]!r}; columns: {', '.join(sorted(columns))}")
    groups: dict[tuple, list[float]] = {}
    for row in rows:
        key = tuple(row[k] for k in by) + (row[against],)
        groups.setdefault(key, []).append(float(row[metric]))
    out = []
    for key in sorted(groups, key=lambda k: tuple((isinstance(v, str), v) for v in k)):
        values = np.array(groups[key])
        finite = values[np.isfinite(values)]
        n = finite.size
        out.append({**dict(zip((*by, against), key)), "n": n, "n_nonfinite": int(values.size - n),
                    "mean": float(finite.mean()) if n else math.nan,
                    "std": float(finite.std(ddof=1)) if n > 1 else math.nan,
                    "min": float(finite.min()) if n else math.nan,
                    "max": float(finite.max()) if n else math.nan})
    return out


def plot_against(stats: Sequence[Mapping[str, Any]], metric: str, against: str, by: Sequence[str] = (),
                 logx: bool = False, logy: bool = False, title: str = "") -> Figure:
    """``metric`` against ``against``, one line per ``by`` combination: mean with error bars of
    one standard deviation and a band from min to max over the rest (``stats`` from :func:`group_stats`).

    A categorical ``against`` (text values) is spread evenly along x with its values as labels.
    """
    from pipeline.plots import _new_figure

    fig = _new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    xs_all = sorted({s[against] for s in stats}, key=lambda v: (isinstance(v, str), v))
    categorical = any(isinstance(v, str) for v in xs_all)
    position = {v: i for i, v in enumerate(xs_all)}
    lines: dict[tuple, list[Mapping[str, Any]]] = {}
    for s in stats:
        lines.setdefault(tuple(s[k] for k in by), []).append(s)
    for key, points in lines.items():
        x = np.array([position[p[against]] if categorical else p[against] for p in points], dtype=float)
        order = np.argsort(x)
        get = lambda name: np.array([points[i][name] for i in order], dtype=float)  # noqa: E731
        label = ", ".join(str(v) for v in key) or metric
        line = ax.errorbar(x[order], get("mean"), yerr=np.nan_to_num(get("std")), marker="o", ms=4,
                           capsize=3, label=label)
        ax.fill_between(x[order], get("min"), get("max"), color=line[0].get_color(), alpha=0.15, lw=0)
    if categorical:
        ax.set_xticks(range(len(xs_all)), [str(v) for v in xs_all])
    elif logx:
        positive = [v for v in xs_all if v > 0]
        ax.set_xscale("symlog", linthresh=min(positive) if positive else 1.0)
    if logy:
        ax.set_yscale("log")
    n = sorted({s["n"] for s in stats})
    ax.set_xlabel(against)
    ax.set_ylabel(metric)
    n_text = str(n[0]) if len(n) == 1 else f"{n[0]}-{n[-1]}"
    ax.set_title(title or f"mean ± std over {n_text} jobs per point, band min to max", fontsize=9)
    ax.grid(True, alpha=0.3)
    if by:
        ax.legend(title=", ".join(by), fontsize=8, title_fontsize=8)
    return fig
