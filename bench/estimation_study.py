"""What the estimator and the disturbance model buy in the realistic world (docs/estimation.md, "Measured").

Run ``python bench/estimation_study.py [--model artifacts/improved] [--records artifacts/realistic]
[--out bench/results/estimation.txt]`` after ``make reproduce``: the controllers' model and design
of ``--model``, the training records (for the noise covariances) and the held-out references of
``--records``, flown in ``conf/world/realistic.yaml``. Variants of one model:

- ``lqr_raw``: Koopman-LQR on the raw measurement (as before estimators);
- ``lqr_kf_nodist``: on the kalman filter without disturbance channels (delay and lag compensated);
- ``lqr_kf``, ``mpc_kf``: offset-free on the kalman filter (the defaults);
- ``pid_raw``, ``pid_kf``: the PID on the measurement and on the filter.

Scores: tracking RMS after 5 s per state group on the true state (means with 95 % bootstrap CIs
over flights, ratios to ``pid_raw`` with paired CIs), then hover at 1.0 and 1.5 N of mean wind and
through a payload step and a motor fault (``pipeline.world_scenarios``, 20 trials each).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.artifacts import load_npz  # noqa: E402
from pipeline.controller_registry import ControllerContext, controller_builders  # noqa: E402
from pipeline.dynamics import QuadrotorParams  # noqa: E402
from pipeline.estimation import EstimatorContext, with_estimators  # noqa: E402
from pipeline.metrics import bootstrap_mean_ci, rms_error_by_group  # noqa: E402
from pipeline.observables import Lifting  # noqa: E402
from pipeline.simulation import DivergenceLimits, simulate_each  # noqa: E402
from pipeline.trajectories import Reference  # noqa: E402
from pipeline.world import World  # noqa: E402
from pipeline.world_scenarios import ScenarioSettings, disturbances, wind_levels  # noqa: E402

GROUPS = ("position", "velocity", "euler", "angular_velocity")
MPC = {"type": "koopman_mpc", "horizon": 24, "block_from": 12, "block_steps": 6}
CONTROLLERS = {
    "lqr_raw": {"type": "koopman_lqr", "estimator": "none", "offset_free": False},
    "lqr_kf_nodist": {"type": "koopman_lqr", "estimator": "kf_nodist", "offset_free": False},
    "lqr_kf": {"type": "koopman_lqr", "estimator": "kalman"},
    "mpc_kf": {**MPC, "estimator": "kalman"},
    "pid_raw": {"type": "pid", "estimator": "none"},
    "pid_kf": {"type": "pid", "estimator": "kalman"},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=REPO / "artifacts/improved")
    parser.add_argument("--records", type=Path, default=REPO / "artifacts/realistic")
    parser.add_argument("--flights", type=int, default=24)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--out", type=Path, default=REPO / "bench/results/estimation.txt")
    args = parser.parse_args()
    model, _ = load_npz(args.model / "identify/model.npz")
    design, _ = load_npz(args.model / "design/lqr.npz")
    traj, _ = load_npz(args.records / "simulate/trajectories.npz")
    world_cfg = yaml.safe_load((REPO / "conf/world/realistic.yaml").read_text())
    world = World.from_config(world_cfg)
    params, dt = QuadrotorParams(), 0.01
    ctx = ControllerContext(params, dt, Lifting.from_json(str(model["lifting"])), model, design)
    kalman = {"type": "kalman", "input_delay": int(world_cfg["latency_steps"]),
              "motor_time_constant": float(world_cfg["motors"]["time_constant"]),
              "measurement_std": world_cfg["sensors"]["noise"]}
    estimators = {"none": {"type": "none"}, "kalman": kalman,
                  "kf_nodist": {**kalman, "disturbance_std": dict.fromkeys(("force", "torque", "position", "attitude"), 0.0)}}
    train = traj["split"] == "train"
    builders = with_estimators(controller_builders(CONTROLLERS, ctx), CONTROLLERS, estimators,
                               EstimatorContext(ctx, (traj["x"][train], traj["u"][train])))
    test = np.flatnonzero(traj["split"] == "test")
    test = test[::max(len(test) // args.flights, 1)][:args.flights]
    n = 2000
    ref = Reference(traj["t"][:n + 1], *(traj[k][test, :n + 1] for k in ("x_ref", "acc_ref", "jerk_ref", "u_ref")))
    limits = DivergenceLimits(5.0, np.radians(90.0), 50.0)
    lines, per = [], {}
    for name, build in builders.items():
        flown, _ = simulate_each(params, build(), ref, dt, limits=limits, world=world, world_seed=(0, 5, 9))
        kept = [i for i, f in enumerate(flown) if f is not None]
        per[name] = {g: np.array([float(np.ravel(rms_error_by_group(flown[i][0][None, 500:], ref.x[i:i + 1, 500:])[g])[0])
                                  for i in kept]) for g in GROUPS}
        cells = [f"{g} {v.mean():.4f} {list(np.round(bootstrap_mean_ci(v, None, 2000, 0.95, np.random.default_rng(1)), 4))}"
                 if v.size else f"{g} -" for g, v in per[name].items()]
        lines.append(f"{name}: diverged {len(test) - len(kept)}/{len(test)}; " + "; ".join(cells))
        print(lines[-1], flush=True)
    base = per["pid_raw"]
    for name, scores in per.items():
        if len(scores["position"]) != len(base["position"]):
            continue
        idx = np.random.default_rng(2).integers(0, len(base["position"]), (2000, len(base["position"])))
        cells = []
        for g in GROUPS:
            ratio = scores[g][idx].mean(1) / base[g][idx].mean(1)
            cells.append(f"{g} {scores[g].mean() / base[g].mean():.3f} [{np.percentile(ratio, 2.5):.3f}, "
                         f"{np.percentile(ratio, 97.5):.3f}]")
        lines.append(f"{name} / pid_raw: " + "; ".join(cells))
        print(lines[-1], flush=True)
    scenario = ScenarioSettings(n_trials=args.trials, duration=10.0, score_after=5.0, steady_window=2.0,
                                wind_forces=(1.0, 1.5), event_time=2.0, payload_scale=1.3, fault_motor=0,
                                fault_efficiency=0.8, tolerance=0.02, recovery_time=3.0)
    for row in wind_levels(params, builders, world, dt, scenario, (0, 5, 6), limits, 2000, 0.95) + \
            disturbances(params, builders, world, dt, scenario, (0, 5, 6), limits, 2000, 0.95):
        lines.append(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}))
        print(lines[-1], flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
