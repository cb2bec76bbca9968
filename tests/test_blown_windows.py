"""Open-loop scoring of a model whose predictions blow up: +inf windows, their fraction, the median."""

from __future__ import annotations

import warnings

import numpy as np

from pipeline.dynamics import QuadrotorParams
from pipeline.evaluation import EvaluationSettings, Flights, Offsets, evaluate, finite_windows
from pipeline.metrics import MEAN_ROW
from pipeline.observables import Lifting
from pipeline.trajectories import hover_reference

DT = 0.01
N_STEPS = 200


def _flights() -> Flights:
    """Four constant 'flights' (open-loop scoring does not need them to be physical): p_x = 0 on the
    first two, 1 m on the others; every group's signal is non-zero (a zero signal scores 0 / 0)."""
    x = np.zeros((4, N_STEPS + 1, 13))
    x[..., 1], x[..., 2], x[..., 3:6], x[..., 10:13] = 1.0, 2.0, 0.5, 0.3
    x[..., 6:10] = [np.cos(0.2), *(np.sin(0.2) / np.sqrt(3.0) * np.ones(3))]  # 0.4 rad about (1, 1, 1)
    x[2:, :, 0] = 1.0
    ref = hover_reference(4, N_STEPS, DT, QuadrotorParams())
    return Flights(t=ref.t, x=x, u=np.zeros((4, N_STEPS, 4)), reference=ref, labels=[f"f{i}" for i in range(4)],
                   family=["zero", "zero", "one", "one"], yaw_mode=["zero"] * 4)


def _settings() -> EvaluationSettings:
    none = Offsets(0.0, 0.0, 0.0, 0.0)
    return EvaluationSettings(horizons=(100,), windows_per_flight=3, max_horizon=150, closed_loop_duration=0.5,
                              closed_loop_offset=none, hover_trials=1, hover_duration=0.1, hover_offset=none,
                              hover_random_heading=False, success_position=0.1, success_attitude=0.1,
                              n_bootstrap=50, confidence=0.95)


def test_blown_up_windows_score_inf_and_are_counted():
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    lifting.fit(_flights().x[:, 0])
    p = lifting.dim
    A = np.eye(p)
    # p_x grows 1e10-fold a step: a window starting at p_x = 1 overflows within 31 steps (inf,
    # then NaN through C); one at p_x = 0 stays exactly 0, and the constant model is exact there.
    column = lifting.names.index("p_x")
    A[column, column] = 1e10
    flights = _flights()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow or invalid-value warnings either
        result = evaluate(A, np.zeros((p, 4)), lifting.C, lifting, flights, QuadrotorParams(), DT, _settings(), {}, 0)
    x_pred = result.predictions[100][0]
    traj = result.predictions[100][2]
    assert set(finite_windows(x_pred).tolist()) == set(np.flatnonzero(traj < 2).tolist())
    rows = {r["group"]: r for r in result.nrmse_rows}
    assert rows["position"]["blown_up"] == 0.5 and rows["position"]["mean"] == np.inf
    assert rows["position"]["std"] == np.inf and rows["position"]["ci_high"] == np.inf
    # Half the windows are exact (0 %) and half are +inf: the median of six 0s and six infs is
    # their midpoint, inf; every other group blows up with p_x through the NaN of 0 * inf.
    assert rows[MEAN_ROW]["blown_up"] == 0.5 and rows[MEAN_ROW]["mean"] == np.inf
    by_family = {(r["family"], r["group"]): r for r in result.scoped_rows["family"]}
    assert by_family[("zero", MEAN_ROW)]["blown_up"] == 0.0 and by_family[("zero", MEAN_ROW)]["mean"] == 0.0
    assert by_family[("zero", MEAN_ROW)]["median"] == 0.0
    assert by_family[("one", MEAN_ROW)]["blown_up"] == 1.0 and by_family[("one", MEAN_ROW)]["median"] == np.inf
    # Once a window is non-finite it stays so: every later step of it is +inf.
    bad = ~np.isfinite(x_pred).all(axis=-1)
    assert np.all(bad[:, 1:] >= bad[:, :-1]) and np.all(x_pred[bad] == np.inf)


def test_a_stable_model_blows_up_nothing():
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    lifting.fit(_flights().x[:, 0])
    p = lifting.dim
    result = evaluate(np.eye(p), np.zeros((p, 4)), lifting.C, lifting, _flights(), QuadrotorParams(), DT,
                      _settings(), {}, 0)
    for row in result.nrmse_rows:
        assert row["blown_up"] == 0.0 and row["mean"] == row["median"] == 0.0
