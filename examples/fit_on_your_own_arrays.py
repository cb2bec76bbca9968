"""Fit a Koopman model on your own state and thrust arrays, save it, and check its predictions.

Here the arrays come from the simulator (a few PD-tracked, dithered helices); with recorded data
they are any ``x`` (flights, steps + 1, 13) and ``u`` (flights, steps, 4) in the layout of
``pipeline.state`` (position m, velocity m/s, quaternion w x y z, body rates rad/s; thrusts N).

    python examples/fit_on_your_own_arrays.py --out model.npz
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline import Flights, QuadrotorParams, fit
from pipeline.controllers import Excitation, GeometricPD
from pipeline.simulation import simulate
from pipeline.trajectories import sample_references


def flights(n: int, seed: int, dt: float = 0.01, duration: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """States (n, N+1, 13) and thrusts (n, N, 4) of ``n`` dithered helices."""
    vehicle = QuadrotorParams()
    ref = sample_references("helix", n, np.random.default_rng(seed), duration=duration, dt=dt, yaw_mode="zero")
    return simulate(vehicle, GeometricPD(vehicle), ref, dt, excitation=Excitation(0.05, 5),
                    rng=np.random.default_rng(seed + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="model.npz", help="where to save the model (default model.npz)")
    parser.add_argument("--flights", type=int, default=8, help="training flights (default 8)")
    args = parser.parse_args()

    x, u = flights(args.flights, seed=1)
    # The five lines: arrays -> flights -> model -> file.
    train = Flights.from_arrays(x, u, dt=0.01)
    observables = [{"name": "const"}, {"name": "x"}, {"name": "R"}, {"name": "thrust_axis_rate"}]
    model = fit(train, observables, "ls", relift_steps=1, bilinear=["R[0,2]", "R[1,2]", "R[2,2]"])
    model.save(args.out)

    # Scored on flights it was not fitted on: 1 s (100 steps) open loop from each start.
    x_test, u_test = flights(4, seed=7)
    x_pred = model.predict(x_test[:, 0], u_test[:, :100])
    error = np.linalg.norm(x_pred[:, :, 0:3] - x_test[:, 1:101, 0:3], axis=-1)
    print(f"fitted p = {model.predictor.lifting.dim} coordinates on {args.flights} flights -> {args.out}")
    print(f"1 s open-loop position error on 4 new flights: median {np.median(error):.2e} m, max {error.max():.2e} m")
    print(f"spectral radius {np.abs(model.spectrum()[0]):.6f}")


if __name__ == "__main__":
    main()
