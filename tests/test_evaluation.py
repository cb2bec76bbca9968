"""Closed-loop scoring: divergence isolation, hover recovery, tracking errors."""

from __future__ import annotations

import numpy as np

from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.evaluation import hover_recovery, tracking_errors
from pipeline.lqr_control import LocalLQR, perturb
from pipeline.simulation import simulate_each
from pipeline.trajectories import hover_reference

PARAMS = QuadrotorParams()
DT = 0.01


class FullThrottleAboveY:
    """Hover thrust, except full thrust (a climb away) for vehicles with p_y > 0.5 m.

    Decided from the state, so it behaves the same in a batch and flown one at a time.
    """

    def reset(self, n_vehicles: int) -> None:
        pass

    def __call__(self, x, ref):
        u = np.array(ref.u, copy=True)
        u[x[:, 1] > 0.5] = PARAMS.thrust_max
        return u


def starts(offsets_x, runaway: int) -> np.ndarray:
    e = np.zeros((len(offsets_x), 12))
    e[:, 0] = offsets_x
    e[runaway, 1] = 1.0
    return perturb(hover_state(), e)


def test_simulate_each_keeps_the_flights_that_did_not_diverge():
    # Full thrust accelerates at g upwards: |p_z| passes 1e3 m after sqrt(2e3 / g) = 14.3 s.
    ref = hover_reference(3, 1500, DT, PARAMS)
    x0 = starts([0.0, 0.0, 0.0], runaway=1)
    flown, notes = simulate_each(PARAMS, FullThrottleAboveY(), ref, DT, x0=x0, labels=["a", "b", "c"])
    assert flown[1] is None and "flight b diverged at t=14." in notes[1]
    for i in (0, 2):
        x, u = flown[i]
        assert notes[i] == "" and x.shape == (1501, 13) and u.shape == (1500, 4)
        np.testing.assert_allclose(x[-1], hover_state(), atol=1e-9)


def test_hover_recovery_counts_successes_and_divergences():
    x0 = starts([0.0, 0.01, 0.5, 0.0], runaway=3)
    lqr = LocalLQR(PARAMS, DT, 1e3 * np.eye(12), np.eye(4))
    hold, lqr = hover_recovery(PARAMS, {"hold": FullThrottleAboveY(), "lqr": lqr}, x0, 1500, DT,
                               success_position=0.05, success_attitude=np.radians(2))
    # Open-loop hover thrust leaves each offset where it is; the fourth vehicle climbs away.
    assert hold["n_diverged"] == 1 and hold["n_success"] == 2
    # Flown in one batch of four: the open-loop drift over 15 s is at rounding level.
    assert abs(hold["max_final_position_error"] - 0.5) <= 1e-6
    assert lqr["n_success"] == 4 and lqr["success_rate"] == 1.0 and lqr["n_diverged"] == 0


def test_tracking_errors_skip_diverged_flights():
    ref = hover_reference(2, 10, DT, PARAMS)
    x = np.array(ref.x[0])
    x[:, 0] += 0.3
    errors = tracking_errors([(x, None), None], ref)
    assert errors["position"]["rms_mean"] == np.sqrt(0.3**2 / 3)
    assert errors["velocity"]["rms_max"] == 0.0
