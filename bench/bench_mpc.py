"""MPC benchmark: step time of the Koopman MPC at horizons 10, 20, 40 and as configured, against CVXPY on the same QP.

Run ``python bench/bench_mpc.py [--artifacts artifacts/improved] [--out bench/results/mpc.json]``
(CVXPY from ``requirements-bench.lock``). The model and design are those of ``--artifacts``
(``identify/model.npz``, ``design/lqr.npz``; ``make reproduce`` writes them); when they are missing,
the simulate, lift, identify and design stages of the ``improved`` experiment are run into a
temporary directory first.

Scenario, one vehicle on one core (``sched_setaffinity``, one BLAS thread): hover recoveries from
large offsets (2 m, 60 deg, 4 rad/s; 3 s each) and fast helices (angular rate 1.0-1.5 rad/s), where
the motor limits bind. Per horizon:

- ``step``: the whole controller step in the loop (lifting, gradient, QP, plan bookkeeping), with
  the QP solved at every step (``shortcut=false``, the worst case) and with the default shortcut
  (the exact unconstrained minimiser when it respects the limits);
- ``qp``: every QP of the loop replayed in the same order, each solved by our OSQP set-up
  (condensed Hessian factored once, vectors updated, warm start from the shifted previous
  solution) and by CVXPY (``Parameter``s for the gradient and bounds, ``warm_start=True``) with
  OSQP at the same tolerances and with Clarabel; the times are wall-clock per solve, CVXPY's
  including its parameter update and canonicalisation. ``first_move_diff_N``: the difference of
  the first move (N, largest motor) between our solution and each peer's (median, p99, max).

Times are medians and 99th percentiles in ms of wall-clock time; ``*_cpu`` are the same steps in
CPU time of the thread (``time.thread_time``), which leaves out the time other processes on a
shared machine take the core away (what inflates the wall-clock p99 there).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.artifacts import load_npz  # noqa: E402
from pipeline.controller_registry import RESERVED_KEYS  # noqa: E402
from pipeline.dynamics import QuadrotorParams, hover_state  # noqa: E402
from pipeline.lqr_control import perturb, sample_offsets  # noqa: E402
from pipeline.mpc import KoopmanMPC, MpcSettings  # noqa: E402
from pipeline.observables import Lifting  # noqa: E402
from pipeline.simulation import simulate_each  # noqa: E402
from pipeline.trajectories import Reference, hover_reference, sample_references  # noqa: E402

HORIZONS = (10, 20, 40)
DT = 0.01
N_HOVER = 4
HOVER_STEPS = 300
N_FAST = 2
FAST_DURATION = 5.0
STAGES = ("simulate", "lift", "identify", "design")


def _artifacts(path: Path) -> Path:
    if (path / "design/lqr.npz").exists() and (path / "identify/model.npz").exists():
        return path
    tmp = Path(tempfile.mkdtemp(prefix="bench_mpc_"))
    for stage in STAGES:
        subprocess.run([sys.executable, "-m", f"stages.{stage}", "experiment=improved",
                        f"artifacts_dir={tmp}", "progress=false"], cwd=REPO, check=True)
    return tmp


def _scenario(params: QuadrotorParams) -> list[tuple[Reference, np.ndarray]]:
    """(reference, x0) pairs of one vehicle each: large-offset recoveries and fast helices."""
    rng = np.random.default_rng(2024)
    runs = []
    offsets = sample_offsets(rng, N_HOVER, 2.0, 0.0, np.radians(60.0), 4.0)
    for e in offsets:
        runs.append((hover_reference(1, HOVER_STEPS, DT, params), perturb(hover_state(), e[None])))
    fast = sample_references("helix", N_FAST, rng, duration=FAST_DURATION, dt=DT, params=params,
                             yaw_mode="zero", radius=[1.0, 3.0], height=[1.0, 6.0], angular_rate=[1.0, 1.5])
    for i in range(N_FAST):
        one = Reference(fast.t, *(a[i:i + 1] for a in (fast.x, fast.acc, fast.jerk, fast.u)))
        runs.append((one, one.x[:, 0]))
    return runs


class _Timed:
    """The controller with each step timed and each QP it solves recorded."""

    def __init__(self, mpc: KoopmanMPC) -> None:
        self.mpc = mpc
        self.step_times: list[float] = []
        self.step_cpu: list[float] = []
        self.qps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        solve = mpc._solve

        def recording(i, g, lo, hi):
            self.qps.append((g.copy(), lo.copy(), hi.copy()))
            return solve(i, g, lo, hi)

        mpc._solve = recording

    def reset(self, n: int) -> None:
        self.mpc.reset(n)

    def preview(self, reference: Reference) -> None:
        self.mpc.preview(reference)

    def __call__(self, x, ref):
        start, cpu = time.perf_counter(), time.thread_time()
        u = self.mpc(x, ref)
        self.step_cpu.append(time.thread_time() - cpu)
        self.step_times.append(time.perf_counter() - start)
        return u


def _stats(seconds: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(seconds)
    failed = ~np.isfinite(ms)
    ms = ms[~failed]
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "n": int(ms.size),
            "failed": int(failed.sum())}


def _fly(make, params, runs) -> _Timed:
    timed = _Timed(make())
    for reference, x0 in runs:
        simulate_each(params, timed, reference, DT, x0=x0)
    return timed


def _replay_ours(mpc: KoopmanMPC, qps) -> tuple[list[float], np.ndarray]:
    import osqp

    P, A = mpc.qp.osqp_problem()
    solver = osqp.OSQP()
    g, lo, hi = qps[0]
    solver.setup(P, g, A, lo, hi, **mpc.settings.osqp_settings())
    times, first, prev = [], [], None
    for g, lo, hi in qps:
        solver.update(q=g, l=lo, u=hi)
        if prev is not None:
            solver.warm_start(x=np.concatenate([prev[4:], prev[-4:]]))
        start = time.perf_counter()
        res = solver.solve(raise_error=False)
        times.append(time.perf_counter() - start)
        prev = res.x
        first.append(res.x[:4])
    return times, np.array(first)


def _replay_cvxpy(mpc: KoopmanMPC, qps, solver: str) -> tuple[list[float], np.ndarray]:
    import cvxpy as cp

    n = mpc.qp.H.shape[0]
    L = np.linalg.cholesky(mpc.qp.H)
    v = cp.Variable(n)
    g, lo, hi = cp.Parameter(n), cp.Parameter(n), cp.Parameter(n)
    # 1/2 v^T H v = 1/2 |L^T v|^2: the same objective in a form CVXPY accepts without a PSD check.
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(L.T @ v) + g @ v), [v >= lo, v <= hi])
    s = mpc.settings
    opts = ({"eps_abs": s.eps_abs, "eps_rel": s.eps_rel, "max_iter": s.max_iter, "polish": s.polishing,
             "adaptive_rho_interval": s.adaptive_rho_interval} if solver == "OSQP" else {})
    times, first = [], []
    for gv, lv, hv in qps:
        start = time.perf_counter()
        g.value, lo.value, hi.value = gv, lv, hv
        try:
            prob.solve(solver=solver, warm_start=True, **opts)
        except cp.error.SolverError:  # counted (``failed``), left out of the times and differences
            times.append(np.nan)
            first.append(np.full(4, np.nan))
            continue
        times.append(time.perf_counter() - start)
        first.append(v.value[:4])
    return times, np.array(first)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", type=Path, default=REPO / "artifacts/improved")
    parser.add_argument("--out", type=Path, default=REPO / "bench/results/mpc.json")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    root = _artifacts(args.artifacts)
    model, _ = load_npz(root / "identify/model.npz")
    design, _ = load_npz(root / "design/lqr.npz")
    sim = json.loads(str(load_npz(root / "simulate/trajectories.npz")[0]["params"])) \
        if (root / "simulate/trajectories.npz").exists() else {}
    params = QuadrotorParams(**{k: sim[k] for k in ("mass", "inertia", "arm_length", "c_tau", "gravity",
                                                    "motor_thrust_min", "motor_thrust_max") if k in sim})
    lifting = Lifting.from_json(str(model["lifting"]))
    runs = _scenario(params)

    def factory(settings: MpcSettings, shortcut: bool):
        d = design
        return lambda: KoopmanMPC(params, lifting, model["A"], model["B"], d["T"], d["A_design"],
                                  d["B_design"], d["Q"], d["R"], d["P"], d["K"],
                                  MpcSettings(**{**settings.__dict__, "shortcut": shortcut}))

    # Plain horizons of N one-step moves, then the configured controller (its move blocking:
    # the same QP size as its horizon, a longer prediction).
    configured = yaml.safe_load((REPO / "conf/controller/koopman_mpc.yaml").read_text())["koopman_mpc"]
    cases = {str(h): MpcSettings(horizon=h) for h in HORIZONS}
    # The option's registry keys and the offset-free switch are not QP settings.
    cases["configured"] = MpcSettings(**{k: v for k, v in configured.items()
                                         if k not in RESERVED_KEYS + ("offset_free",)})
    results = {}
    for name, settings in cases.items():
        every = _fly(factory(settings, False), params, runs)
        default = _fly(factory(settings, True), params, runs)
        ours_t, ours_u = _replay_ours(every.mpc, every.qps)
        row = {
            "qp_variables": settings.horizon * 4,
            "prediction_steps": every.mpc.qp.horizon,
            "step_qp_every_step": _stats(every.step_times),
            "step_qp_every_step_cpu": _stats(every.step_cpu),
            "step_default_shortcut": _stats(default.step_times),
            "step_default_shortcut_cpu": _stats(default.step_cpu),
            "default_share_of_steps_with_a_qp": default.mpc.stats.qp_solves / max(default.mpc.stats.steps, 1),
            "mpc_stats_qp_every_step": every.mpc.stats.to_dict(),
            "qp_ours_osqp": _stats(ours_t),
        }
        for peer in ("OSQP", "CLARABEL"):
            t, u = _replay_cvxpy(every.mpc, every.qps, peer)
            diff = np.max(np.abs(u - ours_u), axis=1)
            diff = diff[np.isfinite(diff)]
            row[f"qp_cvxpy_{peer.lower()}"] = {**_stats(t), "first_move_diff_N": {
                "median": float(np.median(diff)), "p99": float(np.percentile(diff, 99)), "max": float(diff.max())}}
            row[f"ratio_cvxpy_{peer.lower()}_over_ours_median"] = float(np.nanmedian(t) / np.median(ours_t))
        results[name] = row
        print(f"horizon {name} ({row['prediction_steps']} steps): step (QP every step) median {row['step_qp_every_step']['median_ms']:.3f} ms, "
              f"p99 {row['step_qp_every_step']['p99_ms']:.3f} ms (CPU p99 {row['step_qp_every_step_cpu']['p99_ms']:.3f}); QP ours {row['qp_ours_osqp']['median_ms']:.3f} ms, "
              f"CVXPY+OSQP {row['qp_cvxpy_osqp']['median_ms']:.3f} ms, CVXPY+Clarabel "
              f"{row['qp_cvxpy_clarabel']['median_ms']:.3f} ms", flush=True)

    import cvxpy
    import osqp

    out = {
        "scenario": {"hover_recoveries": N_HOVER, "hover_steps": HOVER_STEPS, "fast_helices": N_FAST,
                     "fast_duration_s": FAST_DURATION, "offset": "2 m, 60 deg, 4 rad/s", "dt": DT,
                     "artifacts": str(root)},
        "horizons": results,
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus_used": 1, "cpus": os.cpu_count()},
        "versions": {"osqp": osqp.__version__, "cvxpy": cvxpy.__version__, "numpy": np.__version__},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
