"""The experiments side by side: ``.venv/bin/python -m stages.report artifacts/paper artifacts/improved``.

Reads each experiment's ``evaluate/*.csv``, ``design/modes.md`` and ``report.md`` and writes
one Markdown page (default ``artifacts/report.md``) with Table II for every
experiment beside the paper's numbers, the closed-loop and hover-recovery comparisons, and
links to each experiment's own report and figures. An experiment whose evaluation ran on inputs
that have changed since (a stage rerun alone) is marked stale. ``--readme README.md`` also
rewrites the README's results block from the same tables; ``--check-readme README.md`` only
checks that it is what they give.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

from pipeline import artifacts, tables
from pipeline.errors import PipelineError
from pipeline.inspect import OK, verify_artifact
from pipeline.schemas import CLOSED_LOOP_COLUMNS, HOVER_COLUMNS, NRMSE_COLUMNS
from pipeline.state import STATE_GROUPS

#: The lines around the README's results block (the block between them is generated).
README_BEGIN = "<!-- results: written by `make reproduce` (stages.report --readme) from artifacts/; do not edit -->"
README_END = "<!-- end of results -->"

GROUPS = tuple(STATE_GROUPS) + ("mean",)
WIND_COLUMNS = {"controller": "str", "wind_force": "float", "n_trials": "int", "n_diverged": "int",
                "position_rms": "float", "steady_offset": "float"}
DISTURBANCE_COLUMNS = {"controller": "str", "event": "str", "n_trials": "int", "n_diverged": "int",
                       "n_recovered": "int", "max_error_after": "float"}
_WORLD_LINE = re.compile(r"^World: `([^`]+)`", re.MULTILINE)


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


def world_of(experiment: Path) -> str:
    """The world an experiment flew in, as its own report names it (``ideal`` before worlds existed)."""
    report = experiment / "report.md"
    match = _WORLD_LINE.search(report.read_text()) if report.is_file() else None
    return match.group(1) if match else "ideal"


def _world_tables(experiments: list[Path], names: list[str]) -> list[str]:
    """Wind levels and disturbances of the experiments flown in a non-ideal world, side by side
    (each experiment under its label ``names``)."""
    lines = []
    for stem, columns, keys, title in (
            ("wind_levels", WIND_COLUMNS, ["wind_force"], "Hover against mean wind (drag force at hover, N)"),
            ("disturbances", DISTURBANCE_COLUMNS, ["event"], "Hover through a payload step and a motor fault")):
        table = [{"experiment": n, **r} for n, e in zip(names, experiments) if (e / "evaluate" / f"{stem}.csv").is_file()
                 for r in _rows(e / "evaluate" / f"{stem}.csv", columns)]
        if table:
            lines += [f"## {title}", "", tables.to_markdown(table, ["experiment", *columns])]
    return lines


def stale(experiment: Path) -> str:
    """Why ``experiment``'s evaluation is out of date (an input changed after it ran), or ``""``."""
    windows = experiment / "evaluate" / "windows.npz"
    if not windows.is_file():
        return ""  # tables without their recording (written by hand, or copied alone): nothing to check
    result = verify_artifact(windows, experiment, deep=False)
    return "" if result.status == OK else f"{result.status}: {result.detail}"


def _ci(row: dict[str, str]) -> str:
    return f"{_num(row['mean']):.4g} [{_num(row['ci_low']):.3g}, {_num(row['ci_high']):.3g}]"


def readme_block(experiments: list[Path]) -> str:
    """The README's results block: per experiment, the headline numbers of its evaluate tables."""
    nrmse_cols = dict(NRMSE_COLUMNS, ci_low="float", ci_high="float", n_flights="int")
    table = []
    for e in experiments:
        nrmse = {(int(r["horizon"]), r["group"]): r for r in _rows(e / "evaluate" / "nrmse.csv", nrmse_cols)}
        closed = {(r["controller"], r["group"]): r for r in _rows(e / "evaluate" / "closed_loop.csv", CLOSED_LOOP_COLUMNS)}
        hover = {r["controller"]: r for r in _rows(e / "evaluate" / "hover_recovery.csv", HOVER_COLUMNS)}
        horizons = sorted({h for h, _ in nrmse})
        row = {"experiment": f"`{e.name}`" + (" (stale)" if stale(e) else ""),
               "held-out flights": nrmse[(horizons[0], "mean")]["n_flights"]}
        for h in horizons:
            row[f"NRMSE % H={h}"] = _ci(nrmse[(h, "mean")])
        for name in ("koopman_lqr", "pid"):
            cell = closed.get((name, "position"))
            row[f"{name} position RMS (m)"] = "-" if cell is None else _rms_cell(cell)
            h = hover.get(name)
            row[f"{name} hover"] = "-" if h is None else f"{round(_num(h['success_rate']) * int(h['n_trials']))}/{h['n_trials']}"
        table.append(row)
    columns = list(dict.fromkeys(k for row in table for k in row))
    return "\n".join([
        README_BEGIN, "",
        "NRMSE: open-loop prediction, mean over windows of held-out flights with a 95 % bootstrap CI "
        "(the paper's Table II: 4.5895 ± 3.8114 at H = 150). Tracking: closed-loop position RMS after "
        "`evaluate.score_after`, mean over the held-out flights. Hover: recoveries from random offsets.", "",
        tables.to_markdown([{c: r.get(c, "-") for c in columns} for r in table], columns).rstrip("\n"), "",
        README_END])


def replace_block(text: str, block: str, where: Path) -> str:
    """``text`` with its results block (between :data:`README_BEGIN` and :data:`README_END`) replaced."""
    start, end = text.find(README_BEGIN), text.find(README_END)
    if start < 0 or end < start:
        raise PipelineError(f"{where}: no results block (the lines {README_BEGIN!r} ... {README_END!r})")
    return text[:start] + block + text[end + len(README_END):]


def column_labels(folders: list[Path]) -> list[str]:
    """One distinct label per experiment folder: its name, or as many of its last path parts as
    tell it apart (``a/improved``, ``b/improved``); a folder given twice is numbered."""
    parts = [Path(os.path.abspath(f)).parts for f in folders]
    for depth in range(1, max(map(len, parts), default=1) + 1):
        labels = ["/".join(p[-depth:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return [f"{label} ({n})" for n, label in enumerate(labels, start=1)]


def build(experiments: list[Path], out: Path) -> str:
    """The combined report's Markdown for experiment folders ``experiments``."""
    names = column_labels(experiments)
    worlds = {n: world_of(e) for n, e in zip(names, experiments)}
    nrmse = {n: _rows(e / "evaluate" / "nrmse.csv", NRMSE_COLUMNS) for n, e in zip(names, experiments)}
    closed = {n: _rows(e / "evaluate" / "closed_loop.csv", CLOSED_LOOP_COLUMNS) for n, e in zip(names, experiments)}
    hover = {n: _rows(e / "evaluate" / "hover_recovery.csv", HOVER_COLUMNS) for n, e in zip(names, experiments)}
    horizons = sorted({int(r["horizon"]) for rows in nrmse.values() for r in rows})
    lines = ["# koopman-quad: experiments side by side", "",
             "Open-loop prediction NRMSE (%), mean ± std over windows of held-out flights, beside the "
             "paper's Table II. Each experiment's own report has its config, code version and figures.", "",
             "Worlds (docs/world.md): " + ", ".join(f"`{n}` in `{w}`" for n, w in worlds.items()) + ". In a "
             "non-ideal world the controllers fly on the measured state and every score is against the true one.",
             ""]
    for name, e in zip(names, experiments):
        why = stale(e)
        if why:
            lines += [f"**`{name}` is stale**: its evaluation ran before an input changed ({why}); "
                      f"its numbers below are the old ones. Rerun `make reproduce`.", ""]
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
            table.append({"experiment": name, "world": worlds[name], "controller": r["controller"],
                          "group": r["group"], "rms_mean": _rms_cell(r), "n_diverged": r["n_diverged"]})
    lines += [tables.to_markdown(table, ["experiment", "world", "controller", "group", "rms_mean", "n_diverged"]),
              "## Hover recovery from random offsets", ""]
    table = [{"experiment": name, "world": worlds[name], **r} for name in names for r in hover[name]]
    lines += [tables.to_markdown(table, ["experiment", "world", "controller", "n_trials", "success_rate", "n_diverged"])]
    lines += _world_tables(experiments, names)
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
    parser.add_argument("--readme", type=Path, help="also rewrite this file's results block")
    parser.add_argument("--check-readme", type=Path,
                        help="write nothing; exit 1 if this file's results block is not what the artifacts give")
    args = parser.parse_args(argv)
    try:
        if args.check_readme:
            text = args.check_readme.read_text()
            if replace_block(text, readme_block(args.experiments), args.check_readme) != text:
                print(f"error: {args.check_readme}: results block differs from the artifacts; "
                      f"rerun `make reproduce`", file=sys.stderr)
                return 1
            print(f"report: {args.check_readme}: results block is what the artifacts give", flush=True)
            return 0
        text = build(args.experiments, args.out)
        with artifacts.atomic_write(args.out) as fh:
            fh.write(text.encode())
        if args.readme:
            readme = replace_block(args.readme.read_text(), readme_block(args.experiments), args.readme)
            with artifacts.atomic_write(args.readme) as fh:
                fh.write(readme.encode())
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
