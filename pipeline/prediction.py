"""Open-loop prediction with an identified lifted model, over windows of recorded flights."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import ConfigError, DataError

Array = NDArray[np.float64]


def sample_windows(
    rng: np.random.Generator, flights: ArrayLike, n_steps: int, horizon: int, n_windows: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Random prediction windows: flight indices and start steps, each (n_windows,).

    A window covers steps ``start .. start + horizon`` of its flight, so ``start`` is drawn
    uniformly from ``[0, n_steps - horizon]`` and the flight uniformly from ``flights``.

    Raises
    ------
    ConfigError
        Key ``horizons`` when ``horizon`` is < 1 or longer than a flight; ``n_windows`` < 1.
    DataError
        ``flights`` is empty.
    """
    flights = np.asarray(flights, dtype=np.int64)
    if flights.size == 0:
        raise DataError("no flights to draw prediction windows from")
    if not 1 <= horizon <= n_steps:
        raise ConfigError("horizons", f"each must be in [1, {n_steps}] (flight length), got {horizon}")
    if n_windows < 1:
        raise ConfigError("n_windows", f"must be >= 1, got {n_windows}")
    traj = rng.choice(flights, size=n_windows)
    start = rng.integers(0, n_steps - horizon, size=n_windows, endpoint=True)
    return traj, start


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
