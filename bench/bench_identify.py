"""Identify benchmark: fit time, peak memory and accuracy of the Koopman regression vs peers.

Run ``python -m bench.bench_identify [--sizes 1e4,1e5,1e6] [--out bench/results/identify.json]``
(peers from ``requirements-bench.lock``). The data are closed-loop helix flights of the project's
simulator (GeometricPD plus a small thrust dither), lifted with the paper's 35 observables
(constant, duplicated ``p`` and ``pdot``, scales from 1e-2 to 1e1), m = 4 thrusts; a size N uses
the first N snapshots.

Every (size, case) runs in a fresh subprocess, which loads the data, warms the code path up on
2,000 snapshots, then times the fit (best wall time of 2 to 20 runs within ~2 s; one run if it
takes over 10 s; the CPU time of that run is recorded too) and
measures peak memory as the resident-set high-water mark during the fits minus the resident set
before them (Linux: ``VmHWM`` of /proc/self/status, reset through /proc/self/clear_refs). That
sees torch's and NumPy's allocators alike (tracemalloc sees neither) and includes any copy a
library makes of the input. ``ru_maxrss`` is not used: Linux carries it over from the parent
across fork and exec, which hides everything below the parent's own size. Other processes on
the machine disturb the timings; the best-of-N keeps the least disturbed run. Accuracy is
computed afterwards in the parent on the full data:
``rel_residual = ||z_next - z A^T - u B^T||_F / ||z_next - mean||_F`` and the distance of each
model's one-step predictions from numpy ``lstsq``'s in the same units.

Cases: ours (``pipeline.regression.fit``: ls with the default ``refined`` accumulation, with
Householder QR and with the plain Gram; tls and l1 with the default), numpy
``lstsq`` on ``[z, u]``, pykoop ``Edmd`` (``fit(X=[z, u], y=z_next, n_inputs=4)``), and PyDMD's
DMDc operator (``DMDBUnknownOperator.compute_operator``, the core of ``DMDc.fit``, called directly
because ``DMDc.fit`` only accepts one consecutive trajectory while the data are many flights),
with ``svd_rank=-1`` on ``z_next`` and ``svd_rank_omega`` = our numerical rank, since inverting
the rank deficient Omega's zero singular values would make it meaningless (without the
``ours_ls`` case it gets 0, PyDMD's optimal hard threshold). ``prediction_diff_vs_qr`` is the
distance of a model's one-step predictions from the QR path's, the accuracy the default claims.
``floor_gram`` is not a fit but one torch product ``D^T D`` of the assembled data, the least
any of these reads and computes; the targets are recorded beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

CASES = ("ours_ls", "ours_ls_qr", "ours_ls_gram", "ours_tls", "ours_l1", "numpy_lstsq", "pykoop_edmd",
         "pydmd_dmdc", "floor_gram")
# Not a fit: one torch product D^T D of the assembled (M, 74) data on the same threads, the
# floor; every fit reads the data at least this once.
FLOOR_CASE = "floor_gram"
REFERENCE_CASE = "ours_ls"  # the default (accumulate=refined); time ratios are taken against it
QR_CASE = "ours_ls_qr"  # accuracy of the default is also measured against the Householder QR path
STEPS_PER_FLIGHT = 3000  # the paper's 30 s at dt = 0.01 s
DT = 0.01
WARMUP = 2000
THREADS = "2"
REPEAT_BUDGET_S = 2.0
# The targets at 1e6 snapshots (p = 35, 2 threads): the default, and every method.
TARGET_N = 1_000_000
TARGET_DEFAULT_S = 0.15
TARGET_METHOD_S = 0.3
METHOD_CASES = ("ours_ls", "ours_tls", "ours_l1")
SINGLE_RUN_S = 10.0  # a case slower than this runs once


def _status_mib(key: str) -> float:
    """A memory line of /proc/self/status (``VmRSS``, ``VmHWM``), MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"{key} not in /proc/self/status")


def make_data(n_max: int, out_dir: Path, seed: int = 0) -> None:
    """Simulate and lift enough helix flights for ``n_max`` snapshots; save z, z_next, u (.npy)."""
    from pipeline.controllers import Excitation, GeometricPD
    from pipeline.dynamics import QuadrotorParams
    from pipeline.observables import Lifting, paper_observables
    from pipeline.simulation import simulate
    from pipeline.trajectories import sample_references

    params = QuadrotorParams()
    rng = np.random.default_rng(seed)
    flights = -(-n_max // STEPS_PER_FLIGHT)
    ref = sample_references("helix", flights, rng, duration=STEPS_PER_FLIGHT * DT, dt=DT)
    xs, us = simulate(params, GeometricPD(params), ref, DT, excitation=Excitation(amplitude=0.02), rng=rng)
    lifted = Lifting.from_config(paper_observables())(xs)
    p = lifted.shape[-1]
    np.save(out_dir / "z.npy", lifted[:, :-1].reshape(-1, p)[:n_max])
    np.save(out_dir / "z_next.npy", lifted[:, 1:].reshape(-1, p)[:n_max])
    np.save(out_dir / "u.npy", us.reshape(-1, us.shape[-1])[:n_max])


def _solver(case: str, rank: int) -> Any:
    """``solve(z, z_next, u) -> (K (p, q), extras)`` for a case; imports only what it needs."""
    if case.startswith("ours_"):
        from pipeline.regression import fit

        method, accumulate = {"ours_ls": ("ls", "refined"), "ours_ls_qr": ("ls", "qr"),
                              "ours_ls_gram": ("ls", "gram"), "ours_tls": ("tls", "refined"),
                              "ours_l1": ("l1", "refined")}[case]

        def solve(z: np.ndarray, zn: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, dict]:
            res = fit(z, zn, u, method, accumulate=accumulate)
            extras = {"rank": res.rank, "warnings": res.info["warnings"]}
            for key in ("tls", "l1"):
                if key in res.info:
                    extras[key] = {k: v for k, v in res.info[key].items() if k != "augmented_singular_values"}
            return np.hstack([res.A, res.B]), extras

    elif case == FLOOR_CASE:
        import torch

        def solve(z: np.ndarray, zn: np.ndarray, u: np.ndarray) -> tuple[None, dict]:
            data = assembled.get(len(z))
            if data is None:  # assembled once per size, outside the timed runs after the warm-up
                data = assembled.setdefault(len(z), torch.from_numpy(np.hstack([z, u, zn])))
            data.T @ data
            return None, {}

        assembled: dict[int, Any] = {}

    elif case == "numpy_lstsq":

        def solve(z: np.ndarray, zn: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, dict]:
            coef, _, lstsq_rank, _ = np.linalg.lstsq(np.hstack([z, u]), zn, rcond=None)
            return coef.T, {"rank": int(lstsq_rank)}

    elif case == "pykoop_edmd":
        import pykoop

        def solve(z: np.ndarray, zn: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, dict]:
            est = pykoop.Edmd().fit(np.hstack([z, u]), zn, n_inputs=u.shape[1], episode_feature=False)
            return est.coef_.T, {}

    elif case == "pydmd_dmdc":
        from pydmd.dmdc import DMDBUnknownOperator

        def solve(z: np.ndarray, zn: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, dict]:
            op = DMDBUnknownOperator(svd_rank=-1, svd_rank_omega=rank, tlsq_rank=0)
            basis, b_full = op.compute_operator(z.T, zn.T, u.T)
            a_full = basis @ op.as_numpy_array @ basis.T.conj()
            return np.hstack([np.real(a_full), np.real(b_full)]), {"svd_rank_omega": rank}

    else:
        raise SystemExit(f"unknown case {case!r}; valid: {', '.join(CASES)}")
    return solve


def worker(case: str, n: int, data_dir: Path, rank: int, repeats: int) -> dict[str, Any]:
    """Time one case in this (fresh) process; returns the JSON row printed to stdout."""
    z = np.load(data_dir / "z.npy")[:n]
    zn = np.load(data_dir / "z_next.npy")[:n]
    u = np.load(data_dir / "u.npy")[:n]
    solve = _solver(case, rank)
    solve(z[:WARMUP], zn[:WARMUP], u[:WARMUP])
    if case == FLOOR_CASE:
        solve(z, zn, u)  # assembles the data outside the timed runs
    before = _status_mib("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM to the current resident set
    best, best_cpu, spent, runs = math.inf, math.inf, 0.0, 0
    # At least two runs, so that one disturbed by another process does not stand alone.
    while runs < repeats and (spent < REPEAT_BUDGET_S or (runs < 2 and spent < SINGLE_RUN_S)):
        start, start_cpu = time.perf_counter(), time.process_time()
        k, extras = solve(z, zn, u)
        elapsed = time.perf_counter() - start
        if elapsed < best:
            best, best_cpu = elapsed, time.process_time() - start_cpu
        spent, runs = spent + elapsed, runs + 1
    peak = _status_mib("VmHWM")
    return {"time_s": best, "cpu_s": best_cpu, "runs": runs, "peak_rss_delta_mib": peak - before,
            "K": None if k is None else k.tolist(), **extras}


def _run_case(case: str, n: int, data_dir: Path, rank: int, repeats: int, timeout: float) -> dict[str, Any]:
    env = dict(os.environ, OMP_NUM_THREADS=THREADS, MKL_NUM_THREADS=THREADS, OPENBLAS_NUM_THREADS=THREADS)
    cmd = [sys.executable, "-m", "bench.bench_identify", "--worker", case, "--n", str(n),
           "--data", str(data_dir), "--rank", str(rank), "--repeats", str(repeats)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                              cwd=Path(__file__).resolve().parents[1])
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines() or [f"exit {proc.returncode}"]
        return {"error": f"exit {proc.returncode}: {lines[-1]}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _accuracy(k: np.ndarray, refs: dict[str, np.ndarray], z: np.ndarray, zn: np.ndarray, u: np.ndarray,
              spread: float) -> dict[str, float]:
    p = z.shape[1]
    pred = z @ k[:, :p].T + u @ k[:, p:].T
    row = {"rel_residual": float(np.linalg.norm(zn - pred) / spread),
           "spectral_radius": float(np.abs(np.linalg.eigvals(k[:, :p])).max())}
    for name, k_ref in refs.items():
        pred_ref = z @ k_ref[:, :p].T + u @ k_ref[:, p:].T
        row[f"prediction_diff_vs_{name}"] = float(np.linalg.norm(pred - pred_ref) / spread)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1e4,1e5,1e6", help="comma-separated snapshot counts")
    parser.add_argument("--out", type=Path, default=Path("bench/results/identify.json"))
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per (size, case)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--data", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--rank", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--repeats", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.n, args.data, args.rank, args.repeats)))
        return

    sizes = [int(float(s)) for s in args.sizes.split(",")]
    cases = args.cases.split(",")
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        raise SystemExit(f"unknown cases {unknown}; valid: {', '.join(CASES)}")
    # The reference runs first: its rank is PyDMD's truncation, its time the ratios' base.
    cases = sorted(cases, key=lambda c: (c != REFERENCE_CASE, c != QR_CASE, c != "numpy_lstsq"))
    started = time.perf_counter()
    load_before = os.getloadavg()[0]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench_identify_") as tmp:
        data_dir = Path(tmp)
        t0 = time.perf_counter()
        make_data(max(sizes), data_dir)
        print(f"data: {max(sizes):,} snapshots simulated and lifted in {time.perf_counter() - t0:.1f} s")
        z_all, zn_all, u_all = (np.load(data_dir / f"{name}.npy") for name in ("z", "z_next", "u"))
        header = (f"{'N':>9} {'case':<13} {'time s':>9} {'x ours':>7} {'peak MiB':>9} "
                  f"{'rel resid':>10} {'vs qr':>9} {'vs lstsq':>9} {'rho(A)':>9}")
        print(header)
        for n in sizes:
            z, zn, u = z_all[:n], zn_all[:n], u_all[:n]
            spread = float(np.linalg.norm(zn - zn.mean(axis=0)))
            repeats = 20 if n <= 10_000 else 5 if n <= 100_000 else 3
            rank, ref_time, refs, models = 0, None, {}, {}
            for case in cases:
                out = _run_case(case, n, data_dir, rank, repeats, args.timeout)
                row: dict[str, Any] = {"n": n, "case": case}
                if "error" in out:
                    row["error"] = out["error"]
                    rows.append(row)
                    print(f"{n:>9} {case:<13} failed: {out['error']}")
                    continue
                k = out.pop("K")
                row.update(out)
                if k is None:  # the floor: a time, no model
                    row["time_ratio_vs_ours"] = None if ref_time is None else out["time_s"] / ref_time
                    rows.append(row)
                    print(f"{n:>9} {case:<13} {out['time_s']:>9.4f} "
                          f"{'-' if ref_time is None else format(row['time_ratio_vs_ours'], '.2f'):>7}")
                    continue
                k = np.array(k)
                if case == REFERENCE_CASE:
                    rank, ref_time = out["rank"], out["time_s"]
                row.update(_accuracy(k, refs, z, zn, u, spread))
                if case in (QR_CASE, "numpy_lstsq"):
                    refs["qr" if case == QR_CASE else "lstsq"] = k
                row["time_ratio_vs_ours"] = None if ref_time is None else out["time_s"] / ref_time
                rows.append(row)
                ratio = "-" if ref_time is None else f"{row['time_ratio_vs_ours']:.2f}"
                diffs = [row.get(f"prediction_diff_vs_{r}") for r in ("qr", "lstsq")]
                diffs = ["-" if d is None else f"{d:.1e}" for d in diffs]
                print(f"{n:>9} {case:<13} {out['time_s']:>9.4f} {ratio:>7} {out['peak_rss_delta_mib']:>9.1f} "
                      f"{row['rel_residual']:>10.3e} {diffs[0]:>9} {diffs[1]:>9} {row['spectral_radius']:>9.5f}")
                models[case] = k
            # The default runs first (its time is the ratios' base): its distance from the QR
            # path, the accuracy it claims, is filled in once that has run.
            for row in rows:
                if (row["n"] == n and row["case"] in models and row["case"] != QR_CASE and "error" not in row
                        and "prediction_diff_vs_qr" not in row and "qr" in refs):
                    row.update(_accuracy(models[row["case"]], {"qr": refs["qr"]}, z, zn, u, spread))
                    print(f"{n:>9} {row['case']:<13} prediction difference from {QR_CASE}: "
                          f"{row['prediction_diff_vs_qr']:.1e}")
    timed = {row["case"]: row["time_s"] for row in rows if row["n"] == TARGET_N and "time_s" in row}
    targets = None
    l1_rows = [row for row in rows if row["n"] == TARGET_N and row["case"] == "ours_l1" and "l1" in row]
    l1_converged = bool(l1_rows) and all(row["l1"]["converged"] for row in l1_rows)
    if REFERENCE_CASE in timed:
        targets = {
            "n": TARGET_N,
            "default_s": timed[REFERENCE_CASE], "default_target_s": TARGET_DEFAULT_S,
            "default_met": timed[REFERENCE_CASE] <= TARGET_DEFAULT_S,
            "methods_s": {c: timed.get(c) for c in METHOD_CASES}, "methods_target_s": TARGET_METHOD_S,
            # A time counts only for a finished fit: l1 must have met its duality-gap tolerance.
            "l1_converged": l1_converged,
            "methods_met": l1_converged
            and all(timed.get(c) is not None and timed[c] <= TARGET_METHOD_S for c in METHOD_CASES),
            # The same run's floor, to judge the targets against what this machine can do.
            "floor_s": timed.get(FLOOR_CASE),
        }
        print(f"targets at {TARGET_N:,}: default {timed[REFERENCE_CASE]:.3f} s (<= {TARGET_DEFAULT_S} s: "
              f"{'met' if targets['default_met'] else 'NOT met'}); every method <= {TARGET_METHOD_S} s: "
              f"{'met' if targets['methods_met'] else 'NOT met'}"
              f"{'' if l1_converged else ' (l1 did not converge)'}")
    result = {
        "benchmark": "identify",
        "targets": targets,
        "measurement": ("fresh subprocess per (size, case); time = best wall time of `runs` after a "
                        f"{WARMUP}-snapshot warm-up; memory = VmHWM during the fits - VmRSS before"),
        "data": "GeometricPD helix flights + 0.02 N dither, paper lifting (p = 35), m = 4",
        "accuracy": ("rel_residual = ||z_next - z A^T - u B^T||_F / ||z_next - mean||_F; "
                     "prediction_diff_vs_{lstsq,qr} = ||pred - pred_{lstsq,ours_ls_qr}||_F / ||z_next - mean||_F"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "threads": int(THREADS),
                    # Other processes' load disturbs timings; recorded to judge them.
                    "load_average_1min": [load_before, os.getloadavg()[0]]},
        "total_s": time.perf_counter() - started,
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out} ({result['total_s']:.0f} s)")


if __name__ == "__main__":
    main()
