"""Online benchmark: recursive EDMDc update and in-flight redesign per step, against online DMD (odmd).

Run ``python bench/bench_online.py [--artifacts artifacts/improved] [--out bench/results/online.json]``
(``odmd`` from ``requirements-bench.lock``). The models are those of ``--artifacts``
(``identify/model.npz``, ``design/lqr.npz``); when they are missing, the simulate, lift, identify
and design stages of the ``improved`` experiment are run into a temporary directory first.

Snapshots: four helices (tangent heading, 10 s, the held-out helix ranges) flown by the geometric
data controller with the training dither, lifted with each model's lifting; every snapshot pair
in the heading frame of its first state, as the online controller forms them. Two sizes:

- ``controllers_model``: the lifting of the controllers' model (p coordinates, q = p + 4
  regressors);
- ``predictor``: the prediction model's lifting with its bilinear products (q = p + 4 + the
  product columns): the largest regression the project fits.

Per size, on one core (``sched_setaffinity``, one BLAS thread), every snapshot of the stream is
fed to :class:`pipeline.online.RecursiveEDMDc` (directional and exponential forgetting, the
configured safeguards with the excitation test off so every snapshot is an update) and to
``odmd.OnlineDMD`` (Zhang, Rowley, Deem and Cattafesta 2019) of state size q: online DMD has no
inputs, so it is given the regressor ``[z, u, products]`` as its state and ``[z+, u, products]``
as its successor, whose first p rows are the same regression (its other rows copy the inputs).
Both start from the identified model as a prior of the configured weight and forget with the same
lambda; ``coefficient_difference_exponential_vs_odmd`` is the largest difference between their
final coefficients (exponential forgetting: both solve the same regularised weighted least
squares), relative to the largest coefficient, and ``error_vs_batch_forgetting_1`` each one's
largest difference from the batch solution of that least squares at forgetting 1 (NumPy's
``lstsq`` of the stacked data and prior).

The redesign (:class:`pipeline.online.Redesigner`, Hewer's iteration warm-started from the gain
in use, then the stability check) is timed on the controllers' model, the one the LQR is designed
on, every ``N = 10`` steps of the stream. ``per_step_amortised_ms`` = predictor update +
controllers' model update + redesign / N: the cost per control step of an online controller that
also keeps its predictor up to date. Times are medians in ms of wall-clock time per call, and of
the thread's CPU time (``*_cpu``), which leaves out the time other processes take the core away.
"""

from __future__ import annotations

import argparse
import dataclasses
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

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.bilinear_mpc import BilinearPredictor  # noqa: E402
from pipeline.model import KoopmanModel  # noqa: E402
from pipeline.controllers import Excitation, GeometricPD  # noqa: E402
from pipeline.dynamics import QuadrotorParams  # noqa: E402
from pipeline.observables import Lifting  # noqa: E402
from pipeline.online import OnlineSettings, RecursiveEDMDc, Redesigner, _model_scales  # noqa: E402
from pipeline.simulation import simulate  # noqa: E402
from pipeline.trajectories import sample_references  # noqa: E402

DT = 0.01
N_FLIGHTS = 4
DURATION = 10.0
REDESIGN_EVERY = 10
WINDOW = 50
STAGES = ("simulate", "lift", "identify", "design")


def _artifacts(path: Path) -> Path:
    if (path / "design/lqr.npz").exists() and (path / "identify/model.npz").exists():
        return path
    tmp = Path(tempfile.mkdtemp(prefix="bench_online_"))
    for stage in STAGES:
        subprocess.run([sys.executable, "-m", f"stages.{stage}", "experiment=improved",
                        f"artifacts_dir={tmp}", "progress=false"], cwd=REPO, check=True)
    return tmp


def _flights(params: QuadrotorParams) -> tuple[np.ndarray, np.ndarray]:
    """States (K, N+1, 13) and thrusts (K, N, 4) of dithered helices flown by the data controller."""
    ref = sample_references("helix", N_FLIGHTS, np.random.default_rng(2026), duration=DURATION, dt=DT, params=params,
                            yaw_mode="tangent", radius=(1.0, 5.0), height=(1.0, 6.0), angular_rate=(0.3, 0.8))
    dither = Excitation(amplitude=0.05, hold_steps=5, distribution="uniform")
    return simulate(params, GeometricPD(params), ref, DT, excitation=dither, rng=np.random.default_rng(7))


def _snapshots(lifting: Lifting, x: np.ndarray, u: np.ndarray, extra=None) -> tuple[np.ndarray, np.ndarray]:
    """Regressors ``[z, u(, products)]`` and successors of every snapshot pair, lifted in the frame
    of the first state of its window of ``WINDOW`` steps (as the lift stage; in a state's own
    frame its position is zero and the regression would not be full rank)."""
    phi, y = [], []
    anchor = np.arange(x.shape[1] - 1) // WINDOW * WINDOW
    for xi, ui in zip(x, u):
        z = lifting.lift(xi[:-1], xi[anchor])
        z_next = lifting.lift(xi[1:], xi[anchor])
        inputs = ui if extra is None else extra.inputs(z, ui)
        phi.append(np.hstack([z, inputs]))
        y.append(z_next)
    return np.vstack(phi), np.vstack(y)


def _timed(fn, *args) -> tuple[float, float]:
    w, c = time.perf_counter(), time.thread_time()
    fn(*args)
    return time.perf_counter() - w, time.thread_time() - c


def _median_ms(values: list[float]) -> float:
    return float(np.median(values) * 1e3)


def _stream(phi: np.ndarray, y: np.ndarray, prior: np.ndarray, mode: str, forgetting: float, scale_in, scale_out):
    """Our recursive fit over the stream: (wall, cpu) per update and the final coefficients."""
    q, p = phi.shape[1], y.shape[1]
    settings = dataclasses.replace(OnlineSettings().recursive, mode=mode, forgetting=forgetting, min_excitation=0.0)
    rls = RecursiveEDMDc(q, p, settings, scale_in, scale_out, prior=prior)
    wall, cpu = [], []
    for k in range(len(phi)):
        w, c = _timed(rls.update, phi[k], y[k])
        wall.append(w)
        cpu.append(c)
    return wall, cpu, rls.coefficients(), rls


def _odmd(phi: np.ndarray, y: np.ndarray, prior: np.ndarray, forgetting: float, scale_in):
    """odmd over the stream from the same prior: A = [prior; copy of the inputs], P = the prior's
    inverse information (``scale_in^2 / prior_weight``)."""
    from odmd import OnlineDMD

    q, p = phi.shape[1], y.shape[1]
    succ = np.hstack([y, phi[:, p:]])
    peer = OnlineDMD(q, forgetting)
    peer.A = np.vstack([prior, np.eye(q)[p:]])
    peer._P = np.diag(np.asarray(scale_in) ** 2 / OnlineSettings().recursive.prior_weight)
    wall, cpu = [], []
    for k in range(len(phi)):
        w, c = _timed(peer.update, phi[k], succ[k])
        wall.append(w)
        cpu.append(c)
    return wall, cpu, peer.A[:p]


def _size(name: str, phi: np.ndarray, y: np.ndarray, prior: np.ndarray, scale_in, scale_out, forgetting: float) -> dict:
    row = {"q": int(phi.shape[1]), "p": int(y.shape[1]), "snapshots": int(len(phi))}
    for mode in ("directional", "exponential"):
        wall, cpu, coef, _ = _stream(phi, y, prior, mode, forgetting, scale_in, scale_out)
        row[f"update_{mode}_ms"], row[f"update_{mode}_cpu_ms"] = _median_ms(wall), _median_ms(cpu)
        if mode == "exponential":
            ours = coef
    wall, cpu, theirs = _odmd(phi, y, prior, forgetting, scale_in)
    row["odmd_update_ms"], row["odmd_update_cpu_ms"] = _median_ms(wall), _median_ms(cpu)
    for mode in ("directional", "exponential"):
        row[f"ratio_odmd_over_{mode}"] = row["odmd_update_cpu_ms"] / row[f"update_{mode}_cpu_ms"]
    row["coefficient_difference_exponential_vs_odmd"] = float(np.max(np.abs(ours - theirs)) / np.max(np.abs(ours)))
    # Accuracy at forgetting 1 against the batch solution of the same regularised least squares.
    mu = OnlineSettings().recursive.prior_weight
    scaled = np.vstack([phi / scale_in, np.sqrt(mu) * np.eye(phi.shape[1])])
    target = np.vstack([y / scale_out, np.sqrt(mu) * (prior * scale_in / scale_out[:, None]).T])
    batch = (np.linalg.lstsq(scaled, target, rcond=None)[0] * scale_out / scale_in[:, None]).T
    big = np.max(np.abs(batch))
    row["error_vs_batch_forgetting_1"] = {
        "ours": float(np.max(np.abs(_stream(phi, y, prior, "directional", 1.0, scale_in, scale_out)[2] - batch)) / big),
        "odmd": float(np.max(np.abs(_odmd(phi, y, prior, 1.0, scale_in)[2] - batch)) / big)}
    print(f"{name}: q = {row['q']}, p = {row['p']}: update directional {row['update_directional_cpu_ms']:.4f} ms, "
          f"exponential {row['update_exponential_cpu_ms']:.4f} ms, odmd {row['odmd_update_cpu_ms']:.4f} ms "
          f"(CPU, median); odmd / ours {row['ratio_odmd_over_directional']:.2f} (directional), "
          f"{row['ratio_odmd_over_exponential']:.2f} (exponential); final coefficients differ by "
          f"{row['coefficient_difference_exponential_vs_odmd']:.1e}; at forgetting 1 vs the batch fit: ours "
          f"{row['error_vs_batch_forgetting_1']['ours']:.1e}, odmd {row['error_vs_batch_forgetting_1']['odmd']:.1e}",
          flush=True)
    return row


def _redesign(model: dict, design: dict, lifting: Lifting, phi: np.ndarray, y: np.ndarray, scale_in, scale_out) -> dict:
    """The redesign of the controllers' model every REDESIGN_EVERY snapshots of the stream."""
    settings = OnlineSettings()
    p = y.shape[1]
    redesigner = Redesigner(np.asarray(model["C"]), lifting.constant_column, design["Q_physical"], design["R"],
                            settings.max_closed_loop_radius)
    rls = RecursiveEDMDc(phi.shape[1], p, settings.recursive, scale_in, scale_out,
                         prior=np.hstack([model["A"], model["B"]]))
    current, _, _ = redesigner.design(np.asarray(model["A"]), np.asarray(model["B"]), design["K"])
    wall, cpu, solves, refused = [], [], [], 0
    for k in range(len(phi)):
        rls.update(phi[k], y[k])
        if (k + 1) % REDESIGN_EVERY:
            continue
        w, c = time.perf_counter(), time.thread_time()
        coef = rls.coefficients()
        new, _, n = redesigner.design(coef[:, :p], coef[:, p:], current.K)
        wall.append(time.perf_counter() - w)
        cpu.append(time.thread_time() - c)
        solves.append(n)
        if new is None:
            refused += 1
        else:
            current = new
    return {"redesigns": len(wall), "redesign_ms": _median_ms(wall), "redesign_cpu_ms": _median_ms(cpu),
            "lyapunov_solves_median": float(np.median(solves)), "cold_dare": int(sum(s == 0 for s in solves)),
            "refused": refused}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", type=Path, default=REPO / "artifacts/improved")
    parser.add_argument("--out", type=Path, default=REPO / "bench/results/online.json")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    root = _artifacts(args.artifacts)
    model = dict(np.load(root / "identify/model.npz"))
    design = dict(np.load(root / "design/lqr.npz"))
    params = QuadrotorParams()
    x, u = _flights(params)
    forgetting = OnlineSettings().recursive.forgetting
    lifting = Lifting.from_json(str(model["lifting"]))
    predictor = BilinearPredictor.of(KoopmanModel.from_arrays(model))
    sizes, phi_c, y_c = {}, None, None
    cases = (("controllers_model", lifting, None, np.hstack([model["A"], model["B"]])),
             ("predictor", predictor.lifting, predictor.bilinear,
              np.hstack([predictor.A, predictor.B, predictor.bilinear.N])))
    for name, lift, extra, prior in cases:
        phi, y = _snapshots(lift, x, u, extra)
        if name == "controllers_model":
            scale_in, scale_out = _model_scales(model, y.shape[1])
            phi_c, y_c, s_c = phi, y, (scale_in, scale_out)
        else:
            scale_in = np.sqrt(np.mean(phi ** 2, axis=0))
            scale_out = np.sqrt(np.mean(y ** 2, axis=0))
            scale_in[scale_in == 0] = 1.0
            scale_out[scale_out == 0] = 1.0
        sizes[name] = _size(name, phi, y, prior, scale_in, scale_out, forgetting)
    redesign = _redesign(model, design, lifting, phi_c, y_c, *s_c)
    print(f"redesign every {REDESIGN_EVERY} steps (controllers' model): {redesign['redesign_cpu_ms']:.3f} ms CPU "
          f"(median), {redesign['lyapunov_solves_median']:.0f} Lyapunov solves, {redesign['cold_dare']} cold DAREs, "
          f"{redesign['refused']} refused", flush=True)
    amortised = {
        mode: sizes["predictor"][f"update_{mode}_cpu_ms"] + sizes["controllers_model"][f"update_{mode}_cpu_ms"]
        + redesign["redesign_cpu_ms"] / REDESIGN_EVERY for mode in ("directional", "exponential")}
    print("per step, amortised (predictor + controllers' model update + redesign / N): "
          + ", ".join(f"{mode} {ms:.3f} ms" for mode, ms in amortised.items()) + " (target <= 0.3 ms)", flush=True)
    import odmd
    import scipy

    out = {
        "scenario": {"flights": N_FLIGHTS, "duration_s": DURATION, "dt": DT, "forgetting": forgetting,
                     "redesign_every": REDESIGN_EVERY, "artifacts": str(root)},
        "sizes": sizes,
        "redesign": redesign,
        "per_step_amortised_cpu_ms": amortised,
        "target_ms": 0.3,
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "python": platform.python_version(), "cpus_used": 1, "cpus": os.cpu_count()},
        "versions": {"odmd": getattr(odmd, "__version__", "0.1.3"), "numpy": np.__version__, "scipy": scipy.__version__},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
