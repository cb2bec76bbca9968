"""A finished sweep as one table and figures: ``python -m stages.summary artifacts/sweeps/<name>``.

Reads the sweep's ``sweep.json`` (written by ``stages.sweep`` when the multirun started) and each
job's ``evaluate/nrmse.csv``, ``closed_loop.csv``, ``hover_recovery.csv`` and ``design/lqr.npz``;
writes into the sweep folder

- ``summary.csv``: one row per job, its swept overrides beside every result: ``nrmse_<group>_h<H>``
  (mean over windows, %), ``cl_rms_<controller>_<group>`` and ``cl_diverged_<controller>``
  (closed-loop tracking), ``hover_success_<controller>`` (success rate), ``pbh_min_margin`` (the
  smallest PBH controllability margin over the marginal and unstable modes) and
  ``excluded_modes`` (modes the design left out as uncontrollable);
- ``summary.md``: per ``--metric``, its mean, std, min and max over the jobs that share the
  ``--by`` and ``--against`` values (over seeds, say), the stage runs (``runs.json``: executed or
  restored from the cache, wall time), then the per-job table;
- ``figures/<metric>_vs_<against>.{png,pdf}`` per ``--metric``.

``--against`` defaults to the first numeric swept key other than ``seed`` (else the first swept key); ``--by`` to the other
swept keys except ``seed``; ``--metric`` to the mean NRMSE at the first horizon.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from pipeline import artifacts, figure_files, schemas, sweeps, tables
from pipeline.errors import ArtifactError, ConfigError, PipelineError
from pipeline.schemas import CLOSED_LOOP_COLUMNS, HOVER_COLUMNS, NRMSE_COLUMNS
from stages.sweep import INDEX, RUNS, describe_runs, job_error, read_json


def load_index(sweep_dir: Path) -> dict[str, Any]:
    """The sweep's ``sweep.json``, checked: ``swept`` and ``jobs`` with overrides and folders."""
    path = sweep_dir / INDEX
    if not path.exists():
        raise ArtifactError(path, "missing; is this a sweep folder (python -m stages.reproduce -m ...)?")
    index = read_json(path, "unreadable")
    ok = (isinstance(index, dict) and isinstance(index.get("swept"), list) and isinstance(index.get("jobs"), list)
          and all(isinstance(j, dict) and isinstance(j.get("overrides"), list)
                  and isinstance(j.get("artifacts_dir"), str) for j in index["jobs"]))
    if not ok or not index["jobs"]:
        raise ArtifactError(path, "corrupt: expected swept (list) and jobs (non-empty list of overrides, artifacts_dir)")
    return index


def _table(root: Path, rel: str, columns: dict[str, str]) -> list[dict[str, str]]:
    return artifacts.read_csv(root / rel, columns, missing="missing: the job did not finish (rerun the sweep)")


def job_results(root: Path) -> dict[str, Any]:
    """Every result of the job whose ``artifacts_dir`` is ``root``, flat (see the module docstring)."""
    out: dict[str, Any] = {}
    for r in _table(root, "evaluate/nrmse.csv", NRMSE_COLUMNS):
        out[f"nrmse_{r['group']}_h{int(r['horizon'])}"] = float(r["mean"])
    for r in _table(root, "evaluate/closed_loop.csv", CLOSED_LOOP_COLUMNS):
        out[f"cl_rms_{r['controller']}_{r['group']}"] = float(r["rms_mean"])
        out[f"cl_diverged_{r['controller']}"] = int(r["n_diverged"])
    for r in _table(root, "evaluate/hover_recovery.csv", HOVER_COLUMNS):
        out[f"hover_success_{r['controller']}"] = float(r["success_rate"])
    path = root / "design" / "lqr.npz"
    arrays, _ = artifacts.load_npz(path, schemas.schema_for("design/lqr.npz"), producer="design")
    try:
        report = json.loads(str(arrays["report"]))
        margins = [float(m["controllability_margin"]) for m in report["marginal_modes"]]
        out["excluded_modes"] = len(report["excluded_modes"])
    except (ValueError, KeyError, TypeError):
        raise ArtifactError(path, "report: no marginal_modes / excluded_modes with controllability margins") from None
    out["pbh_min_margin"] = min(margins) if margins else math.inf
    return out


def collect(sweep_dir: Path) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """One row per job that finished (its swept override values, ``job`` (its folder) and its
    results), the swept keys, and a line per job that did not (why: its recorded error, or
    the result it lacks)."""
    index = load_index(sweep_dir)
    swept = [k.lstrip("+~") for k in index["swept"]]
    rows, failed = [], []
    for job in index["jobs"]:
        values = sweeps.override_values(job["overrides"])
        root = sweep_dir / job["artifacts_dir"]  # absolute when outside the sweep folder
        label = f"{job['artifacts_dir']} ({' '.join(job['overrides']) or 'no overrides'})"
        recorded = job_error(sweep_dir, root)
        if recorded is not None:
            failed.append(f"{label}: {recorded.get('error', 'failed')}")
            continue
        try:
            results = job_results(root)
        except ArtifactError as err:
            failed.append(f"{label}: {err}")
            continue
        rows.append({**{k: values.get(k) for k in swept}, "job": job["artifacts_dir"], **results})
    if not rows:
        raise ArtifactError(sweep_dir, f"no job of the sweep finished ({len(failed)} failed; first: {failed[0]})")
    return rows, swept, failed


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    return columns


def _runs(sweep_dir: Path) -> dict[str, Any] | None:
    """The sweep's ``runs.json`` (written when it ended), ``None`` if it has none."""
    path = sweep_dir / RUNS
    if not path.is_file():
        return None
    runs = read_json(path)
    try:
        describe_runs(runs)
        float(runs["wall_s"]), int(runs["jobs"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ArtifactError(path, f"unreadable or corrupt: {err}") from None
    return runs


def _shown(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows for Markdown: floats with 4 significant digits (PBH margins span decades)."""
    return [{k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()} for row in rows]


def _figure_name(metric: str, against: str) -> str:
    return f"{metric}_vs_{against}".replace("/", "_")


def build(sweep_dir: Path, metrics: list[str], against: str | None, by: list[str] | None,
          log: list[str]) -> tuple[str, int, int]:
    """Write ``summary.csv``, figures, and return the Markdown and the numbers of jobs that
    finished and failed."""
    rows, swept, failed = collect(sweep_dir)
    columns = _columns(rows)
    for row in rows:
        for c in columns:
            row.setdefault(c, math.nan)
    if not metrics:
        first = next((c for c in columns if c.startswith("nrmse_mean_h")), None)
        metrics = [first] if first else []
    unknown = [m for m in metrics if m not in columns]
    if unknown:
        raise ConfigError("--metric", f"no column {unknown[0]!r}; columns: {', '.join(columns)}")
    if against is None:
        numeric = [k for k in swept if all(isinstance(r[k], (int, float)) for r in rows)]
        against = next(iter([k for k in numeric if k != "seed"] + [k for k in swept if k != "seed"] + swept), None)
    if by is None:
        by = [k for k in swept if k not in ("seed", against)]
    with artifacts.atomic_write(sweep_dir / "summary.csv") as fh:
        fh.write(tables.to_csv(rows, columns).encode())
    lines = [f"# Sweep {sweep_dir.name}: {len(rows)} jobs" + (f" ({len(failed)} more failed)" if failed else ""), "",
             f"Swept: {', '.join(f'`{k}`' for k in swept) or 'nothing'}. Per-job results: `summary.csv`.", ""]
    if failed:
        lines += ["## Failed jobs", "", "Left out of every statistic below:", "",
                  *[f"- {line}" for line in failed], ""]
    for metric in metrics:
        if against is None:
            raise ConfigError("--against", f"no numeric swept key to plot against; swept: {', '.join(swept)}")
        stats = sweeps.group_stats(rows, metric, against, by)
        name = _figure_name(metric, against)
        fig = sweeps.plot_against(stats, metric, against, by, logx=against in log, logy=metric in log)
        figure_files.save_figure(fig, sweep_dir / "figures" / name)
        rest = [k for k in swept if k not in (*by, against)]
        lines += [f"## `{metric}` against `{against}`" + (f" per {', '.join(f'`{k}`' for k in by)}" if by else ""),
                  "", f"Statistics over {', '.join(f'`{k}`' for k in rest) or 'single jobs'}.", "",
                  tables.to_markdown(_shown(stats), [*by, against, "n", "mean", "std", "min", "max"]),
                  f"![{name}](figures/{name}.png)", ""]
    runs = _runs(sweep_dir)
    if runs is not None:
        lines += ["## Stage runs", "", f"{runs['jobs']} jobs in {runs['wall_s']:.0f} s wall (`runs.json`):", "",
                  *[f"- {line}" for line in describe_runs(runs)], ""]
    shown = [*swept, *[c for c in columns if c.startswith(("nrmse_mean_h", "hover_success_", "pbh_min_margin"))]]
    lines += ["## Jobs", "", tables.to_markdown(_shown(rows), [c for c in columns if c in shown])]
    text = "\n".join(lines)
    with artifacts.atomic_write(sweep_dir / "summary.md") as fh:
        fh.write(text.encode())
    return text, len(rows), len(failed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stages.summary", description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="sweep folder (holds sweep.json), e.g. artifacts/sweeps/noise")
    parser.add_argument("--metric", action="append", default=[], help="column to plot (repeatable)")
    parser.add_argument("--against", help="swept key on the x axis")
    parser.add_argument("--by", action="append", help="swept key drawn as separate lines (repeatable)")
    parser.add_argument("--log", action="append", default=[], help="metric or key drawn on a log axis (repeatable)")
    args = parser.parse_args(argv)
    try:
        _, n, failed = build(args.sweep, args.metric, args.against, args.by, args.log)
    except PipelineError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    also = f" ({failed} failed: listed in summary.md)" if failed else ""
    print(f"summary: {n} jobs{also} -> {args.sweep / 'summary.md'}, {args.sweep / 'summary.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
