"""Bilinear RTI-MPC benchmark: step time at horizon 20 on one core, beside the linear Koopman MPC at the same horizon.

Run ``python bench/bench_bilinear_mpc.py [--artifacts artifacts/improved] [--out bench/results/bilinear_mpc.json]``.
The model and design are those of ``--artifacts`` (built as in ``bench/bench_mpc.py`` when missing).
Scenario and timing as ``bench/bench_mpc.py`` (one vehicle, one core, one BLAS thread; hover recoveries
from 2 m, 60 deg, 4 rad/s and fast helices): the whole controller step, wall-clock and thread CPU
time, median and 99th percentile in ms, and the ratio of the bilinear MPC's to the linear one's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_mpc import _artifacts, _fly, _scenario, _stats  # noqa: E402

from pipeline.artifacts import load_npz  # noqa: E402
from pipeline.bilinear_mpc import BilinearPredictor  # noqa: E402
from pipeline.model import KoopmanModel  # noqa: E402
from pipeline.bilinear_mpc import BilinearMPC, BilinearMpcSettings  # noqa: E402
from pipeline.dynamics import QuadrotorParams  # noqa: E402
from pipeline.mpc import KoopmanMPC, MpcSettings  # noqa: E402
from pipeline.observables import Lifting  # noqa: E402

HORIZON = 20


class _AsKoopmanMpc:
    """The bilinear MPC with the ``_solve`` signature :class:`bench_mpc._Timed` wraps (QPs not replayed here)."""

    def __init__(self, mpc: BilinearMPC) -> None:
        self.inner = mpc
        self.stats = mpc.stats

    def _solve(self, *args):
        return self.inner._solve(*args)

    def reset(self, n):
        self.inner.reset(n)

    def preview(self, reference):
        self.inner.preview(reference)

    def __call__(self, x, ref):
        return self.inner(x, ref)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", type=Path, default=REPO / "artifacts/improved")
    parser.add_argument("--out", type=Path, default=REPO / "bench/results/bilinear_mpc.json")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    root = _artifacts(args.artifacts)
    model, _ = load_npz(root / "identify/model.npz")
    design, _ = load_npz(root / "design/lqr.npz")
    sim = json.loads(str(load_npz(root / "simulate/trajectories.npz")[0]["params"]))
    params = QuadrotorParams(**{k: sim[k] for k in ("mass", "inertia", "arm_length", "c_tau", "gravity",
                                                    "motor_thrust_min", "motor_thrust_max") if k in sim})
    lifting = Lifting.from_json(str(model["lifting"]))
    runs = _scenario(params)
    d = design
    linear = _fly(lambda: KoopmanMPC(params, lifting, model["A"], model["B"], d["T"], d["A_design"], d["B_design"],
                                     d["Q"], d["R"], d["P"], d["K"], MpcSettings(horizon=HORIZON)), params, runs)
    pred = BilinearPredictor.of(KoopmanModel.from_arrays(model))
    bilinear = _fly(lambda: _AsKoopmanMpc(BilinearMPC(params, pred, d["Q_physical"], d["R"],
                                                      BilinearMpcSettings(horizon=HORIZON))), params, runs)
    rows = {"koopman_mpc": {"step": _stats(linear.step_times), "step_cpu": _stats(linear.step_cpu),
                            "stats": linear.mpc.stats.to_dict(), "lifted_dim": int(model["A"].shape[0])},
            "bilinear_mpc": {"step": _stats(bilinear.step_times), "step_cpu": _stats(bilinear.step_cpu),
                             "stats": bilinear.mpc.stats.to_dict(), "lifted_dim": int(pred.A.shape[0]),
                             "bilinear_columns": int(pred.bilinear.n_columns)}}
    ratio = {k: rows["bilinear_mpc"][k]["p99_ms"] / rows["koopman_mpc"][k]["p99_ms"] for k in ("step", "step_cpu")}
    import osqp

    out = {"horizon": HORIZON, "scenario": "bench/bench_mpc.py (_scenario)", "artifacts": str(root), "controllers": rows,
           "ratio_p99_bilinear_over_linear": ratio,
           "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus_used": 1,
                       "cpus": os.cpu_count()},
           "versions": {"osqp": osqp.__version__, "numpy": np.__version__}}
    for name, row in rows.items():
        print(f"{name} (horizon {HORIZON}, p = {row['lifted_dim']}): step median {row['step']['median_ms']:.3f} ms, "
              f"p99 {row['step']['p99_ms']:.3f} ms (CPU p99 {row['step_cpu']['p99_ms']:.3f} ms)", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
