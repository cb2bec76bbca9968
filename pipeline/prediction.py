"""Open-loop prediction with an identified lifted model, over windows of recorded flights."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import ConfigError, DataError
from pipeline.observables import Lifting

Array = NDArray[np.float64]


def predict(A: ArrayLike, B: ArrayLike, C: ArrayLike, z0: ArrayLike, u: ArrayLike) -> Array:
    """Roll ``z+ = A z + B u`` from ``z0`` and map back with ``x = C z``.

    Parameters
    ----------
    A, B, C : (p, p), (p, m), (n, p) arrays
        The identified model.
    z0 : (W, p) array
        Lifted initial states of ``W`` windows.
    u : (W, H, m) array
        Recorded inputs over each window, N.

    Returns
    -------
    (W, H, n) array
        Predicted states at steps 1..H after the window start (step 0 is known, not predicted).
    """
    A, B, C = (np.asarray(m, dtype=np.float64) for m in (A, B, C))
    z = np.asarray(z0, dtype=np.float64).copy()
    u = np.asarray(u, dtype=np.float64)
    out = np.empty(u.shape[:2] + (C.shape[0],))
    for k in range(u.shape[1]):
        z = z @ A.T + u[:, k] @ B.T
        out[:, k] = z @ C.T
    return out


def predict_windows(
    A: ArrayLike, B: ArrayLike, C: ArrayLike, lifting: Lifting, x: Array, u: Array,
    traj: ArrayLike, start: ArrayLike, horizon: int,
) -> tuple[Array, Array]:
    """Open-loop predictions of recorded windows and the truth they are scored against.

    Parameters
    ----------
    A, B, C
        The identified model; ``lifting`` the observables it was identified with.
    x, u : (K, N+1, 13), (K, N, 4) arrays
        Recorded flights (states, motor thrusts in N).
    traj, start : (W,) arrays
        Flight index and start step of each window.
    horizon : int
        Steps predicted after each start.

    Returns
    -------
    x_pred, x_true : (W, horizon, 13) arrays
        Predicted and recorded states at steps ``start + 1 .. start + horizon``, world frame. A
        ``heading``-frame lifting predicts in the frame of each window's first state
        (:meth:`~pipeline.observables.Lifting.lift`) and maps the prediction back.
    """
    traj, start = np.asarray(traj), np.asarray(start)
    steps = start[:, None] + np.arange(horizon + 1)[None]
    x_win, u_win = x[traj[:, None], steps], u[traj[:, None], steps[:, :-1]]
    x0 = x_win[:, 0]
    x_pred = predict(A, B, C, lifting.lift(x0, x0), u_win)
    return lifting.to_world(x_pred, x0[:, None]), x_win[:, 1:]


def sample_windows_per_flight(
    rng: np.random.Generator, flights: ArrayLike, n_steps: int, horizon: int, per_flight: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``per_flight`` random windows on every flight: flight indices and start steps, each (F * per_flight,).

    Every flight contributes equally, so statistics per family or heading cover all of its
    flights. Starts are uniform in ``[0, n_steps - horizon]``.

    Raises
    ------
    ConfigError
        Key ``horizons`` for a horizon outside ``[1, n_steps]``; ``windows_per_flight`` < 1.
    DataError
        ``flights`` is empty.
    """
    flights = np.asarray(flights, dtype=np.int64)
    if flights.size == 0:
        raise DataError("no flights to draw prediction windows from")
    if not 1 <= horizon <= n_steps:
        raise ConfigError("horizons", f"each must be in [1, {n_steps}] (flight length), got {horizon}")
    if isinstance(per_flight, bool) or not isinstance(per_flight, (int, np.integer)) or per_flight < 1:
        raise ConfigError("windows_per_flight", f"must be an integer >= 1, got {per_flight!r}")
    traj = np.repeat(flights, per_flight)
    start = rng.integers(0, n_steps - horizon, size=traj.size, endpoint=True)
    return traj, start
