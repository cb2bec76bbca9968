"""The ladder from the paper as published to a paper controller that flies: ``python -m stages.ladder``.

Each rung of ``conf/ladder/<ladder>.yaml`` is a set of config overrides on an experiment (its
``experiment``); every rung runs the five stages (``python -m stages.reproduce``, one child
process each, so the stage cache shares what rungs have in common) into
``<out>/<rung>/`` under the ladder's ``common`` overrides, and the ladder's table is written to
``<out>/ladder.{csv,md}``: per rung its overrides (the csv also has ``adds``, those not in the
rung before it), the open-loop
NRMSE at the first horizon per state group beside Table II, the Koopman-LQR's divergences and
position tracking RMS on the held-out flights, and its hover recovery. ``make ladder`` runs it;
overrides after ``--`` go to every rung (e.g. ``-- evaluate.hover_recovery.n_trials=20`` while
developing).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from pipeline import artifacts, tables
from pipeline.errors import ConfigError, PipelineError
from pipeline.state import STATE_GROUPS

REPO = Path(__file__).resolve().parent.parent
GROUPS = tuple(STATE_GROUPS) + ("mean",)
CONTROLLER = "koopman_lqr"
NRMSE_COLUMNS = {"horizon": "int", "group": "str", "mean": "float"}
CLOSED_LOOP_COLUMNS = {"controller": "str", "group": "str", "rms_mean": "float", "n_flights": "int",
                       "n_diverged": "int"}
HOVER_COLUMNS = {"controller": "str", "n_trials": "int", "n_success": "int", "n_diverged": "int"}
COLUMNS = (["rung", "overrides", "says"] + [f"nrmse_{g}" for g in GROUPS]
           + ["below_table_ii", "helices_diverged", "tracking_position_rms_m", "hover_success", "hover_diverged"])
CSV_COLUMNS = COLUMNS[:2] + ["adds"] + COLUMNS[2:]


def load_ladder(path: Path) -> dict[str, Any]:
    """The ladder file: ``experiment``, ``common`` (overrides) and ``rungs`` (``name``, ``says``, ``overrides``).

    Raises
    ------
    ConfigError
        Keyed by the entry that is missing or malformed.
    """
    try:
        cfg = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except (OSError, ValueError) as exc:
        raise ConfigError("ladder", f"cannot read {path} ({exc})") from exc
    if not isinstance(cfg, dict) or not isinstance(cfg.get("experiment"), str):
        raise ConfigError("experiment", f"{path}: must name the experiment the rungs start from")
    rungs = cfg.get("rungs")
    if not isinstance(rungs, list) or not rungs:
        raise ConfigError("rungs", f"{path}: must be a non-empty list")
    names = set()
    for i, rung in enumerate(rungs):
        if not isinstance(rung, dict) or not isinstance(rung.get("name"), str) or not rung["name"]:
            raise ConfigError(f"rungs[{i}].name", "must be a non-empty string")
        if rung["name"] in names or "/" in rung["name"]:
            raise ConfigError(f"rungs[{i}].name", f"{rung['name']!r} repeats a rung or contains '/'")
        names.add(rung["name"])
        if not isinstance(rung.get("overrides", []), list):
            raise ConfigError(f"rungs[{i}].overrides", "must be a list of overrides")
    if not isinstance(cfg.get("common", []), list):
        raise ConfigError("common", f"{path}: must be a list of overrides")
    return cfg


def run_rung(experiment: str, rung: dict[str, Any], common: list[str], extra: list[str], out: Path) -> None:
    """The five stages of one rung into ``out / rung["name"]`` (a child process)."""
    argv = [sys.executable, "-m", "stages.reproduce", f"experiment={experiment}",
            f"artifacts_dir={out / rung['name']}", *common, *rung.get("overrides", []), *extra]
    proc = subprocess.run(argv, cwd=REPO, env=dict(os.environ, PYTHONHASHSEED="0"))
    if proc.returncode != 0:
        raise PipelineError(f"rung {rung['name']!r} failed (exit {proc.returncode}): {' '.join(argv[2:])}")


def _read(path: Path, columns: dict[str, str]) -> list[dict[str, str]]:
    return artifacts.read_csv(path, columns, missing="missing; the rung did not run to the end")


def rung_row(rung: dict[str, Any], folder: Path, previous: list[str]) -> dict[str, Any]:
    """The table row of a rung whose artifacts are in ``folder``."""
    nrmse = _read(folder / "evaluate" / "nrmse.csv", NRMSE_COLUMNS)
    first = min(int(r["horizon"]) for r in nrmse)
    means = {r["group"]: float(r["mean"]) for r in nrmse if int(r["horizon"]) == first}
    closed = [r for r in _read(folder / "evaluate" / "closed_loop.csv", CLOSED_LOOP_COLUMNS)
              if r["controller"] == CONTROLLER and r["group"] == "position"]
    hover = [r for r in _read(folder / "evaluate" / "hover_recovery.csv", HOVER_COLUMNS) if r["controller"] == CONTROLLER]
    if not closed or not hover:
        raise PipelineError(f"{folder}: no {CONTROLLER} rows in evaluate/ (the ladder flies {CONTROLLER})")
    c, h = closed[0], hover[0]
    rms = float(c["rms_mean"])
    overrides = rung.get("overrides", [])
    return {"rung": rung["name"], "overrides": " ".join(overrides) or "-",
            "adds": " ".join(o for o in overrides if o not in previous) or "-",
            "says": rung.get("says", ""),
            **{f"nrmse_{g}": means[g] for g in GROUPS},
            "below_table_ii": all(means[g] < tables.PAPER_NRMSE[g][0] for g in GROUPS),
            "helices_diverged": f"{c['n_diverged']}/{c['n_flights']}",
            "tracking_position_rms_m": "-" if math.isnan(rms) else rms,
            "hover_success": f"{h['n_success']}/{h['n_trials']}", "hover_diverged": int(h["n_diverged"])}


def table(ladder: dict[str, Any], out: Path) -> list[dict[str, Any]]:
    """Table II's row, then one row per rung (artifacts read from ``out``)."""
    rows: list[dict[str, Any]] = [{"rung": "Table II (paper)", "overrides": "-", "adds": "-", "says": "the paper's reported NRMSE",
                                   **{f"nrmse_{g}": tables.PAPER_NRMSE[g][0] for g in GROUPS},
                                   "below_table_ii": "-", "helices_diverged": "-", "tracking_position_rms_m": "-",
                                   "hover_success": "-", "hover_diverged": "-"}]
    previous: list[str] = []
    for rung in ladder["rungs"]:
        rows.append(rung_row(rung, out / rung["name"], previous))
        previous = rung.get("overrides", [])
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(prog="python -m stages.ladder", description=__doc__.splitlines()[0])
    parser.add_argument("--ladder", type=Path, default=REPO / "conf" / "ladder" / "paper.yaml",
                        help="the rungs (default conf/ladder/paper.yaml)")
    parser.add_argument("--out", type=Path, default=Path("artifacts/ladder"), help="folder of the rungs and the table")
    parser.add_argument("--table-only", action="store_true", help="rebuild the table from rungs already run")
    args = parser.parse_args(own)
    try:
        ladder = load_ladder(args.ladder)
        out = args.out.resolve()
        if not args.table_only:
            for rung in ladder["rungs"]:
                run_rung(ladder["experiment"], rung, ladder.get("common", []), extra, out)
        rows = table(ladder, out)
        with artifacts.atomic_write(out / "ladder.csv") as fh:
            fh.write(tables.to_csv(rows, CSV_COLUMNS).encode())
        with artifacts.atomic_write(out / "ladder.md") as fh:
            fh.write(tables.to_markdown(rows, COLUMNS, digits=3).encode())
    except PipelineError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: the table was not written", file=sys.stderr)
        return 130
    print(f"ladder: {len(ladder['rungs'])} rungs -> {out / 'ladder.md'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
