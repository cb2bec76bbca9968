"""Predict with a trained model: load ``identify/model.npz`` and predict held-out flights open loop.

The model file says how to predict (frame, re-lift period, bilinear terms): the predictions are
those of the ``evaluate`` stage.

    python examples/predict_with_a_trained_model.py artifacts/improved/identify/model.npz \\
        artifacts/improved/simulate/trajectories.npz
    python examples/predict_with_a_trained_model.py model.npz        # flights simulated here
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline import Flights, KoopmanModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a model file (identify/model.npz or KoopmanModel.save)")
    parser.add_argument("trajectories", nargs="?", help="simulate/trajectories.npz (default: simulate 4 helices)")
    parser.add_argument("--horizon", type=int, default=150, help="steps predicted (default 150)")
    args = parser.parse_args()

    model = KoopmanModel.load(args.model)
    if args.trajectories:
        flights = Flights.load(args.trajectories, split="test")
    else:
        from fit_on_your_own_arrays import flights as simulated

        flights = Flights.from_arrays(*simulated(4, seed=11), dt=model.dt)
    x_pred = model.predict(flights.x[:, 0], flights.u[:, :args.horizon])
    error = np.linalg.norm(x_pred[..., 0:3] - flights.x[:, 1:args.horizon + 1, 0:3], axis=-1)
    print(f"{model.method} model, p = {model.predictor.lifting.dim}, frame {model.predictor.lifting.frame}, "
          f"re-lift every {model.relift_steps or args.horizon} steps of {model.dt} s")
    for label, e in zip(flights.labels, error):
        print(f"{label}: position error after {args.horizon * model.dt:g} s {e[-1]:.3e} m (max {e.max():.3e} m)")


if __name__ == "__main__":
    main()
