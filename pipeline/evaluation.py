"""Closed-loop scores of any controller: hover recovery and reference tracking."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from pipeline.controllers import Controller
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.lqr_control import state_error
from pipeline.metrics import rms_error_by_group
from pipeline.simulation import simulate_each
from pipeline.state import STATE_GROUPS
from pipeline.trajectories import Reference, hover_reference

Array = NDArray[np.float64]


def hover_recovery(
    params: QuadrotorParams, controllers: Mapping[str, Controller], x0: Array, n_steps: int, dt: float,
    success_position: float, success_attitude: float, progress: bool = False,
) -> list[dict[str, Any]]:
    """How often each controller brings the vehicle from ``x0`` back to hover at the origin.

    Parameters
    ----------
    params
        Vehicle parameters.
    controllers
        Name -> controller, each flown from every initial state.
    x0 : (n, 13) array
        Initial states (offsets from hover).
    n_steps, dt
        Flight length in steps of ``dt`` s.
    success_position, success_attitude
        A trial succeeds when, at the end, the position error is at most ``success_position``
        (m) and the attitude error angle at most ``success_attitude`` (rad), without diverging.

    Returns
    -------
    list of dict
        Per controller: ``n_trials``, ``n_success``, ``success_rate``, ``n_diverged``, median and
        max final position error (m; NaN when every trial diverged).
    """
    n = x0.shape[0]
    ref = hover_reference(n, n_steps, dt, params)
    labels = [f"hover/{i}" for i in range(n)]
    rows = []
    for name, controller in controllers.items():
        flown, _ = simulate_each(params, controller, ref, dt, x0=x0, labels=labels, progress=progress)
        final = np.array([x[-1] for x, _ in filter(None, flown)]).reshape(-1, x0.shape[1])
        err = state_error(final, np.broadcast_to(hover_state(), final.shape))
        pos = np.linalg.norm(err[:, 0:3], axis=1)
        # |2 vec(q_err)| = 2 sin(angle / 2): the exact error angle, whatever its size.
        angle = 2.0 * np.arcsin(np.clip(np.linalg.norm(err[:, 6:9], axis=1) / 2.0, 0.0, 1.0))
        success = (pos <= success_position) & (angle <= success_attitude)
        rows.append({
            "controller": name, "n_trials": n, "n_success": int(success.sum()),
            "success_rate": float(success.sum() / n), "n_diverged": n - final.shape[0],
            "median_final_position_error": float(np.median(pos)) if pos.size else float("nan"),
            "max_final_position_error": float(pos.max()) if pos.size else float("nan"),
        })
    return rows


def tracking_errors(flown: list[tuple[Array, Array] | None], reference: Reference,
                    start: int = 0) -> dict[str, dict[str, float]]:
    """Tracking RMS per state group over the flights that did not diverge: mean and max, per group.

    Parameters
    ----------
    flown
        Per flight ``(x (N+1, 13), u)`` or ``None`` (diverged), as :func:`simulate_each` returns.
    reference
        The references flown.
    start
        First time step scored (to leave the start transient out).
    """
    rms = [rms_error_by_group(xu[0][start:], reference.x[i, start:])
           for i, xu in enumerate(flown) if xu is not None]
    out = {}
    for group in STATE_GROUPS:
        vals = np.array([r[group] for r in rms])
        out[group] = {"rms_mean": float(vals.mean()) if rms else float("nan"),
                      "rms_max": float(vals.max()) if rms else float("nan")}
    return out
