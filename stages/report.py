"""The experiments side by side: ``python -m stages.report artifacts/paper artifacts/improved``.

Reads each experiment's ``evaluate/*.csv``, ``design/modes.md`` and ``report.md`` and writes
one Markdown page (default ``artifacts/report.md``) with Table II for every
experiment beside the paper's numbers, the closed-loop and hover-recovery comparisons, and
links to each experiment's own report and figures.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from pipeline import artifacts, tables
from pipeline.errors import PipelineError
from pipeline.schemas import CLOSED_LOOP_COLUMNS, HOVER_COLUMNS, NRMSE_COLUMNS
from pipeline.state import STATE_GROUPS

GROUPS = tuple(STATE_GROUPS) + ("mean",)


def _rows(path: Path, columns: dict[str, str]) -> list[dict[str, str]]:
    return artifacts.read_csv(path, columns, missing="missing; run `make reproduce` (or `python -m stages.evaluate`) first")


def _num(value: str) -> float:
    return float(value)


def _rms_cell(row: dict[str, str]) -> float | str:
    """The mean tracking RMS, or ``diverged n/n`` where no flight survived to be scored."""
    rms = _num(row["rms_mean"])
    if math.isnan(rms):
        return f"diverged {row['n_diverged']}/{row['n_flights']}"
    return rms


def build(experiments: list[Path], out: Path) -> str:
    """The combined report's Markdown for experiment folders ``experiments``."""
    names = [e.name for e in experiments]
    nrmse = {e.name: _rows(e / "evaluate" / "nrmse.csv", NRMSE_COLUMNS) for e in experiments}
    closed = {e.name: _rows(e / "evaluate" / "closed_loop.csv", CLOSED_LOOP_COLUMNS) for e in experiments}
    hover = {e.name: _rows(e / "evaluate" / "hover_recovery.csv", HOVER_COLUMNS) for e in experiments}
    horizons = sorted({int(r["horizon"]) for rows in nrmse.values() for r in rows})
    lines = ["# koopman-quad: experiments side by side", "",
             "Open-loop prediction NRMSE (%), mean ± std over windows of held-out flights, beside the "
             "paper's Table II. Each experiment's own report has its config, code version and figures.", ""]
    for h in horizons:
        table = []
        for group in GROUPS:
            row = {"group": group, "Table II": "{:.4f} ± {:.4f}".format(*tables.PAPER_NRMSE[group])}
            for name in names:
                match = [r for r in nrmse[name] if r["group"] == group and int(r["horizon"]) == h]
                row[name] = (f"{_num(match[0]['mean']):.4f} ± {_num(match[0]['std']):.4f}" if match else "-")
            table.append(row)
        lines += [f"## H = {h} steps", "", tables.to_markdown(table, ["group", "Table II"] + names)]
    lines += ["## Closed-loop tracking RMS on held-out flights (mean over flights, after `evaluate.score_after`)", ""]
    table = []
    for name in names:
        for r in closed[name]:
            table.append({"experiment": name, "controller": r["controller"], "group": r["group"],
                          "rms_mean": _rms_cell(r), "n_diverged": r["n_diverged"]})
    lines += [tables.to_markdown(table, ["experiment", "controller", "group", "rms_mean", "n_diverged"]),
              "## Hover recovery from random offsets", ""]
    table = [{"experiment": name, **r} for name in names for r in hover[name]]
    lines += [tables.to_markdown(table, ["experiment", "controller", "n_trials", "success_rate", "n_diverged"])]
    modes = [(name, e / "design" / "modes.md") for name, e in zip(names, experiments)]
    if any(path.is_file() for _, path in modes):
        lines += ["## Slowest closed-loop modes and the observables they live on", ""]
        for name, path in modes:
            if path.is_file():
                lines += [f"### {name}", "", path.read_text()]
    lines += ["## Per-experiment reports", ""]
    lines += [f"- [{name}]({os.path.relpath(e / 'report.md', out.parent)})" for name, e in zip(names, experiments)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stages.report", description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="+", type=Path, help="experiment artifact folders")
    parser.add_argument("--out", type=Path, default=Path("artifacts/report.md"))
    args = parser.parse_args(argv)
    try:
        text = build(args.experiments, args.out)
        with artifacts.atomic_write(args.out) as fh:
            fh.write(text.encode())
    except PipelineError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: nothing was written", file=sys.stderr)
        return 130
    try:
        print(f"report: {len(args.experiments)} experiments -> {args.out}", flush=True)
    except BrokenPipeError:
        # A closed stdout (`make reproduce | head`) does not undo a written report.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(main())
