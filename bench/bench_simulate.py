"""Closed-loop simulation throughput: vehicle-steps per second, GeometricPD controller included.

Run ``python -m bench.bench_simulate [--out PATH] [--repeats N]``. Each batch size flies helix
references (3000 steps for K <= 100, fewer for larger batches, at least 50); the best of
``--repeats`` runs is reported (the least disturbed by other processes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from pipeline.controllers import GeometricPD
from pipeline.dynamics import QuadrotorParams
from pipeline.simulation import simulate
from pipeline.trajectories import sample_references

BATCH_SIZES = (1, 100, 1000, 10_000)
DT = 0.01
TARGETS = {1: 5_000.0, 1000: 1e6}  # vehicle-steps/s the project asks for


def measure(n_vehicles: int, n_steps: int, repeats: int) -> float:
    """Best vehicle-steps per second over ``repeats`` closed-loop runs of ``n_steps`` steps."""
    params = QuadrotorParams()
    ref = sample_references("helix", n_vehicles, np.random.default_rng(0), duration=n_steps * DT, dt=DT)
    controller = GeometricPD(params)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        simulate(params, controller, ref, DT)
        best = min(best, time.perf_counter() - start)
    return n_vehicles * n_steps / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench/results/simulate.json"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    rows = []
    print(f"{'K':>7} {'steps':>6} {'vehicle-steps/s':>16} {'steps/s':>10} {'target':>10}")
    for k in BATCH_SIZES:
        n_steps = max(50, min(3000, 300_000 // k))
        rate = measure(k, n_steps, args.repeats)
        target = TARGETS.get(k)
        rows.append({"n_vehicles": k, "n_steps": n_steps, "vehicle_steps_per_s": rate,
                     "steps_per_s": rate / k, "target_vehicle_steps_per_s": target,
                     "meets_target": None if target is None else rate > target})
        shown = "-" if target is None else f"{target:.0e}"
        print(f"{k:>7} {n_steps:>6} {rate:>16.4g} {rate / k:>10.4g} {shown:>10}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"controller": "GeometricPD", "dt": DT, "repeats": args.repeats, "numpy": np.__version__,
            "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
