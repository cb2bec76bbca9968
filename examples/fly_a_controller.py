"""Fly a controller built by name from a model in the simulator: Koopman-LQR on a helix.

    python examples/fly_a_controller.py model.npz
    python examples/fly_a_controller.py artifacts/improved/identify/model.npz --design artifacts/improved/design/lqr.npz
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline import KoopmanModel
from pipeline.simulation import simulate
from pipeline.trajectories import sample_references

# The paper's weights (conf/design/paper.yaml): position, velocity, attitude, rates; thrusts.
Q_DIAG = [100.0] * 3 + [1.0] * 3 + [1.0] * 3 + [1.0] * 3
R_DIAG = [1.0] * 4


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a model file")
    parser.add_argument("--design", help="a design/lqr.npz (default: design the LQR here with the paper's weights)")
    parser.add_argument("--controller", default="koopman_lqr", help="controller type (default koopman_lqr)")
    parser.add_argument("--duration", type=float, default=5.0, help="seconds flown (default 5)")
    args = parser.parse_args()

    model = KoopmanModel.load(args.model)
    reference = sample_references("helix", 2, np.random.default_rng(3), duration=args.duration, dt=model.dt,
                                  yaw_mode="zero", params=model.vehicle)
    ctrl = model.controller(args.controller, reference, design=args.design, q_diag=Q_DIAG, r_diag=R_DIAG)
    # One command by hand (t in s, x the measured state), then whole flights in the simulator.
    print("first command (N):", np.round(ctrl.command(0.0, reference.x[:, 0]), 4).tolist())
    x0 = reference.x[:, 0] + np.r_[0.2, -0.2, 0.1, np.zeros(10)]
    x, u = simulate(model.vehicle, ctrl.controller, reference, model.dt, x0=x0)
    error = np.linalg.norm(x[:, :, 0:3] - reference.x[:, :, 0:3], axis=-1)
    settled = error[:, int(1.0 / model.dt):]
    print(f"{args.controller}: position RMS after the first second {np.sqrt(np.mean(settled ** 2)):.3e} m, "
          f"max {settled.max():.3e} m; thrusts {u.min():.3f}..{u.max():.3f} N")


if __name__ == "__main__":
    main()
