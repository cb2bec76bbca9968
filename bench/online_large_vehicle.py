"""The online controller on the larger vehicle against a Koopman-LQR identified on that vehicle.

Run after the improved experiment and the same experiment identified on the larger vehicle
(docs/online.md, "The larger vehicle", gives the commands)::

    python bench/online_large_vehicle.py --nominal artifacts/improved --large artifacts/large \\
        [--out bench/results/online_large_vehicle.json]

Both fly the stress stage's online references (``stress.online``: 20 slow helices, 20 s, seed 0's
stream) on the vehicle ``stress.online.large_vehicle`` describes: the online controller from the
nominal model with the nominal feedforward, the Koopman-LQR from the model identified on the
larger vehicle with that vehicle's feedforward. Scored: the position RMS from 10 s to the end,
mean over flights with its 95 % bootstrap CI, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.controller_registry import ControllerContext, controller_builders  # noqa: E402
from pipeline.dynamics import QuadrotorParams  # noqa: E402
from pipeline.metrics import bootstrap_mean_ci  # noqa: E402
from pipeline.observables import Lifting  # noqa: E402
from pipeline.simulation import DivergenceLimits, simulate_each  # noqa: E402
from pipeline.stress import online_scenarios  # noqa: E402
from pipeline.trajectories import sample_references  # noqa: E402

DT = 0.01
SCORE_FROM = 10.0
ONLINE_STREAM = 15  # stages.stress's stream for the online references


def _context(root: Path, params: QuadrotorParams) -> ControllerContext:
    model = dict(np.load(root / "identify/model.npz"))
    design = dict(np.load(root / "design/lqr.npz"))
    return ControllerContext(params, DT, Lifting.from_json(str(model["lifting"])), model, design)


def _score(params, build, reference, limits) -> tuple[np.ndarray, int]:
    flown, notes = simulate_each(params, build(), reference, DT, limits=limits)
    k = int(round(SCORE_FROM / DT))
    rms = [float(np.sqrt(np.mean(np.sum((xu[0][k:, :3] - reference.x[i, k:, :3]) ** 2, axis=1))))
           for i, xu in enumerate(flown) if xu is not None]
    return np.array(rms), sum(bool(n) for n in notes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nominal", type=Path, default=REPO / "artifacts/improved")
    parser.add_argument("--large", type=Path, default=REPO / "artifacts/large")
    parser.add_argument("--out", type=Path, default=REPO / "bench/results/online_large_vehicle.json")
    args = parser.parse_args()
    cfg = OmegaConf.to_container(OmegaConf.load(REPO / "conf/stress/default.yaml"))["online"]
    limits = DivergenceLimits.from_config(OmegaConf.to_container(OmegaConf.load(REPO / "conf/divergence/default.yaml")))
    nominal = QuadrotorParams()
    large = next(s for s in online_scenarios(nominal, cfg) if s.name.startswith("vehicle")).plant
    refs = {}
    for name, params in (("nominal", nominal), ("large", large)):
        refs[name] = sample_references(cfg["family"], int(cfg["n_flights"]), np.random.default_rng([0, ONLINE_STREAM]),
                                       duration=cfg["duration"], dt=DT, params=params, yaw_mode=cfg["yaw_mode"],
                                       **cfg["ranges"])
    online = controller_builders({"online": {"type": "online_lqr"}},
                                 _context(args.nominal, nominal))["online"]
    identified = controller_builders({"koopman_lqr": {"type": "koopman_lqr", "estimator": "none", "offset_free": False}},
                                     _context(args.large, large))["koopman_lqr"]
    rng = np.random.default_rng(1)
    out = {"vehicle": {"mass": large.mass, "inertia": list(large.inertia), "arm_length": large.arm_length},
           "score_from_s": SCORE_FROM}
    for name, build, ref in (("online_from_nominal_model", online, refs["nominal"]),
                             ("lqr_identified_on_vehicle", identified, refs["large"])):
        rms, n_div = _score(large, build, ref, limits)
        ci = bootstrap_mean_ci(rms, None, 2000, 0.95, rng) if rms.size else (float("nan"), float("nan"))
        out[name] = {"n_flights": ref.n_flights, "n_diverged": n_div, "pos_rms_mean": float(rms.mean()),
                     "ci_low": ci[0], "ci_high": ci[1]}
        print(name, out[name], flush=True)
    out["ratio_online_over_identified"] = out["online_from_nominal_model"]["pos_rms_mean"] / \
        out["lqr_identified_on_vehicle"]["pos_rms_mean"]
    print(f"ratio online / identified: {out['ratio_online_over_identified']:.2f} (target <= 2)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
