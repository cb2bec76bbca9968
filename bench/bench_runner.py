"""Runner benchmark: what the stage runner itself costs, beside the stages' own work.

Run ``python bench/bench_runner.py [--out bench/results/runner.json] [--repeats 5]``. It builds the
``paper``, ``improved`` and ``helix`` experiments on small flights into a temporary folder (with a
private stage cache), then measures

- ``overhead_s`` per stage: the wall time of ``stages._runner.execute`` minus the time its
  stage's body took (with the children writing its outputs beside it), for a stage that runs (``force=true``: folder lock, input hashes, provenance
  and fingerprint, staging, manifest, publishing to the cache, the swap), one restored from the
  cache (a fresh folder) and one found up to date; medians over ``--repeats`` runs, in this
  process, bodies timed by wrapping them;
- ``noop_reproduce_s``: a no-op ``make reproduce`` (``python -m stages.launch`` over the three
  experiments, every stamp valid), wall time of the whole command, median and max;
- ``noop_full_check_s``: the same with the stamps removed, so every experiment runs the full
  check of every stage (imports, config, hashes) and finds it up to date.

Targets (README): overhead <= 0.3 s per stage; a no-op ``make reproduce`` <= 0.5 s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
EXPERIMENTS = ("paper", "improved", "helix")
#: Small flights: the runner is under test, not the numerics.
SMALL = ["simulate.train.n_per_case=1", "simulate.test.n_per_case=1", "simulate.duration=4.0",
         "evaluate.horizons=[50,100]", "evaluate.windows_per_flight=3", "evaluate.max_horizon=120",
         "evaluate.closed_loop_duration=2.0", "evaluate.score_after=0.5",
         "evaluate.hover_recovery.n_trials=4", "evaluate.hover_recovery.duration=2.0",
         "evaluate.n_bootstrap=100", "evaluate.mcap_flights=1", "progress=false"]


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "2"),
               MKL_NUM_THREADS=os.environ.get("MKL_NUM_THREADS", "2"),
               OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _launch(parent: Path, cache: Path) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "stages.launch", "--artifacts", str(parent), *EXPERIMENTS, "--",
                    *SMALL, f"cache_dir={cache}"], cwd=REPO, env=_env(), check=True, capture_output=True)
    return time.perf_counter() - start


def _stage_overheads(root: Path, cache: Path, repeats: int) -> dict[str, dict[str, float]]:
    """Per stage, the runner's own wall time (execute minus body) when it runs, restores, is up to date."""
    from hydra import compose, initialize_config_dir

    from stages import _runner, reproduce

    bodies = {name: module.body for name, module in reproduce.MODULES.items()}
    body_time: dict[str, float] = {}

    def timed(name: str):
        def body(run):
            start = time.perf_counter()
            try:
                return bodies[name](run)
            finally:
                body_time[name] = time.perf_counter() - start
        return body

    def config(folder: Path, *extra: str):
        with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
            return compose("config", overrides=["experiment=improved", f"artifacts_dir={folder}",
                                                f"cache_dir={cache}", *SMALL, *extra])

    join = _runner.StageRun.join_aside

    def timed_join(run) -> None:
        # Children writing outputs beside the body (simulate's MCAP) are the stage's own work.
        start = time.perf_counter()
        try:
            join(run)
        finally:
            body_time[run.stage] += time.perf_counter() - start

    _runner.StageRun.join_aside = timed_join
    found: dict[str, dict[str, list[float]]] = {s: {"run": [], "restore": [], "up_to_date": []}
                                                for s in _runner.STAGE_ORDER}
    for repeat in range(repeats):
        fresh = root / f"fresh-{repeat}"
        for mode, cfg in (("run", config(root / "improved", "force=true")), ("restore", config(fresh)),
                          ("up_to_date", config(fresh))):
            for name in _runner.STAGE_ORDER:
                body_time[name] = 0.0
                start = time.perf_counter()
                _runner.execute(name, cfg, timed(name))
                found[name][mode].append(time.perf_counter() - start - body_time[name])
    return {s: {m: round(statistics.median(v), 3) for m, v in modes.items()} for s, modes in found.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "runner.json")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-runner-") as tmp:
        parent, cache = Path(tmp) / "artifacts", Path(tmp) / "cache"
        build_s = _launch(parent, cache)
        noop = [_launch(parent, cache) for _ in range(args.repeats)]
        full = []
        for _ in range(args.repeats):
            for name in EXPERIMENTS:
                (parent / name / ".reproduce-stamp.json").unlink(missing_ok=True)
            full.append(_launch(parent, cache))
        overheads = _stage_overheads(parent, cache, args.repeats)
    worst = max(v for modes in overheads.values() for v in modes.values())
    result = {
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                    "load_1min": round(os.getloadavg()[0], 2)},
        "build_s": round(build_s, 1),
        "noop_reproduce_s": {"median": round(statistics.median(noop), 3), "max": round(max(noop), 3),
                             "target": 0.5},
        "noop_full_check_s": {"median": round(statistics.median(full), 3), "max": round(max(full), 3)},
        "overhead_s": overheads,
        "overhead_worst_s": worst,
        "overhead_target_s": 0.3,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"no-op make reproduce: {result['noop_reproduce_s']['median']:.3f} s (median of {args.repeats}, "
          f"max {result['noop_reproduce_s']['max']:.3f} s; target 0.5 s)")
    print(f"no-op full check (no stamps): {result['noop_full_check_s']['median']:.2f} s")
    for stage, modes in overheads.items():
        print(f"{stage}: runner overhead " + ", ".join(f"{m} {v:.3f} s" for m, v in modes.items()))
    print(f"worst runner overhead {worst:.3f} s per stage (target 0.3 s) -> {args.out}")


if __name__ == "__main__":
    main()
