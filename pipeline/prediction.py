"""Open-loop prediction with an identified lifted model, over windows of recorded flights."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.bilinear import Bilinear
from pipeline.errors import ConfigError, DataError
from pipeline.observables import Lifting
from pipeline.state import QUATERNION

Array = NDArray[np.float64]


def predict(A: ArrayLike, B: ArrayLike, C: ArrayLike, z0: ArrayLike, u: ArrayLike,
            bilinear: Bilinear | None = None) -> Array:
    """Roll ``z+ = A z + B u (+ N (bilinear products))`` from ``z0`` and map back with ``x = C z``.

    Parameters
    ----------
    A, B, C : (p, p), (p, m), (n, p) arrays
        The identified model.
    z0 : (W, p) array
        Lifted initial states of ``W`` windows.
    u : (W, H, m) array
        Recorded inputs over each window, N.
    bilinear : Bilinear, optional
        Fitted bilinear terms (:mod:`pipeline.bilinear`), formed from the *predicted* ``z``.

    Returns
    -------
    (W, H, n) array
        Predicted states at steps 1..H after the window start (step 0 is known, not predicted).
    """
    A, B, C = (np.asarray(m, dtype=np.float64) for m in (A, B, C))
    z = np.asarray(z0, dtype=np.float64).copy()
    u = np.asarray(u, dtype=np.float64)
    out = np.empty(u.shape[:2] + (C.shape[0],))
    with_terms = bilinear is not None and bilinear.n_columns > 0
    # An unstable model's rollout overflows to inf (then NaN): an outcome, scored as +inf by the
    # evaluation, not a fault to warn about.
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(u.shape[1]):
            z_next = z @ A.T + u[:, k] @ B.T
            if with_terms:
                z_next += bilinear.term(z, u[:, k])
            z = z_next
            out[:, k] = z @ C.T
    return out


def predict_windows(
    A: ArrayLike, B: ArrayLike, C: ArrayLike, lifting: Lifting, x: Array, u: Array,
    traj: ArrayLike, start: ArrayLike, horizon: int, relift_steps: int | None = None,
    bilinear: Bilinear | None = None,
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
    relift_steps : int or None
        ``None``: lift the window's first state once and roll the linear model over the whole
        horizon. ``k``: roll ``k`` steps, map the prediction back to a state and lift that
        predicted state again (in a ``heading`` lifting, in the frame anchored at it; its
        quaternion normalised), and so on.
        Only the first recorded state and the recorded inputs are used either way.
    bilinear : Bilinear, optional
        The model's fitted bilinear input terms, if it has any.

    Returns
    -------
    x_pred, x_true : (W, horizon, 13) arrays
        Predicted and recorded states at steps ``start + 1 .. start + horizon``, world frame. A
        ``heading``-frame lifting predicts in the frame of each segment's first state
        (:meth:`~pipeline.observables.Lifting.lift`) and maps the prediction back.

    Raises
    ------
    ConfigError
        Key ``relift_steps`` for a value that is not ``None`` or an integer >= 1.
    """
    if relift_steps is not None and (isinstance(relift_steps, bool) or not isinstance(relift_steps, (int, np.integer))
                                     or relift_steps < 1):
        raise ConfigError("relift_steps", f"must be null or an integer >= 1 (steps), got {relift_steps!r}")
    traj, start = np.asarray(traj), np.asarray(start)
    steps = start[:, None] + np.arange(horizon + 1)[None]
    x_win, u_win = x[traj[:, None], steps], u[traj[:, None], steps[:, :-1]]
    return rollout(A, B, C, lifting, x_win[:, 0], u_win, relift_steps, bilinear), x_win[:, 1:]


def rollout(A: ArrayLike, B: ArrayLike, C: ArrayLike, lifting: Lifting, x0: Array, u: Array,
            relift_steps: int | None = None, bilinear: Bilinear | None = None) -> Array:
    """Open-loop prediction from states: lift ``x0``, roll the model under ``u``, map back.

    Parameters
    ----------
    A, B, C, lifting, bilinear
        The model, as in :func:`predict_windows`.
    x0 : (W, 13) array
        Initial states, world frame.
    u : (W, H, 4) array
        Motor thrusts over the horizon, N.
    relift_steps : int or None
        As in :func:`predict_windows` (not checked here).

    Returns
    -------
    (W, H, 13) array
        Predicted states at steps 1..H, world frame.
    """
    horizon = u.shape[1]
    segment = horizon if relift_steps is None else int(relift_steps)
    x_pred = np.empty(u.shape[:2] + (x0.shape[-1],))
    for k in range(0, horizon, segment):
        with np.errstate(over="ignore", invalid="ignore"):  # a blown-up window: see predict
            part = predict(A, B, C, lifting.lift(x0, x0), u[:, k:k + segment], bilinear)
            x_pred[:, k:k + segment] = lifting.to_world(part, x0[:, None])
            # A predicted quaternion is only nearly unit; lifting it again as it is compounds the
            # error through the quadratic R terms (the rollout blows up), so it goes back onto the
            # unit sphere, where every state the model was fitted on lies.
            x0 = x_pred[:, k + part.shape[1] - 1].copy()
            x0[:, QUATERNION] /= np.linalg.norm(x0[:, QUATERNION], axis=-1, keepdims=True)
    # Past a blow-up a window is NaN or inf in places: all of it non-finite beyond that step, so
    # every score and recording sees the same thing.
    bad = np.logical_or.accumulate(~np.isfinite(x_pred).all(axis=-1), axis=1)
    x_pred[bad] = np.inf
    return x_pred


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
