"""RTI-MPC on the bilinear predictor: equal to the linear MPC on a linear model, the condensed QP
against a direct rollout, limits held, fallbacks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.bilinear import Bilinear
from pipeline.bilinear_mpc import BilinearMPC, BilinearMpcSettings, BilinearPredictor, error_factors
from pipeline.control_design import design_lqr, physical_state_map
from pipeline.controller_registry import ControllerContext, controller_builders
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.errors import ConfigError
from pipeline.lqr_control import perturb, sample_offsets
from pipeline.model import KoopmanModel, LinearModel
from pipeline.mpc import KoopmanMPC, MpcSettings
from pipeline.observables import Lifting
from pipeline.regression import FitResult
from pipeline.simulation import simulate
from pipeline.state import STATE_DIM
from pipeline.trajectories import ReferenceSample, hover_reference

PARAMS = QuadrotorParams()
DT = 0.01
QP = np.diag([1e3] * 3 + [3e2] * 3 + [3e3] * 3 + [3.0] * 3)
TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}


@pytest.fixture(scope="module")
def linear():
    """A controllable linear lifted model on [1, x] (the hover linearisation padded into the lifted
    state, as tests/test_mpc.py) whose affine term makes hover at the hover thrust an exact equilibrium."""
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    rng = np.random.default_rng(7)
    p = lifting.dim
    A = np.eye(p)
    A[1:4, 4:7] += DT * np.eye(3)
    A[4:7, 8:11] += DT * 9.81 * np.array([[0, 2.0, 0], [-2.0, 0, 0], [0, 0, 0]])
    A[8:11, 11:14] += 0.5 * DT * np.eye(3)
    B = np.zeros((p, 4))
    B[6] = DT / PARAMS.mass
    mix = np.array([[-1, -1, 1, 1], [-1, 1, 1, -1], [-1, 1, -1, 1]], float)
    B[11:14] = DT * mix * np.array([0.086 / 2.5e-4, 0.086 / 2.32e-4, 0.013 / 3.738e-4])[:, None]
    A += 1e-4 * rng.normal(size=(p, p)) * (np.arange(p) > 0)
    A[0] = np.eye(p)[0]
    A[7, 7] = 0.5
    z_h = lifting(hover_state()[None])[0]
    A[:, 0] += z_h - A @ z_h - B @ np.full(4, PARAMS.hover_thrust)
    C = np.zeros((STATE_DIM, p))
    C[:, 1:] = np.eye(STATE_DIM)
    return BilinearPredictor(A, B, C, lifting, Bilinear.none())


def hover_sample(n: int) -> ReferenceSample:
    return ReferenceSample(np.repeat(hover_state()[None], n, axis=0), np.zeros((n, 3)),
                           np.full((n, 4), PARAMS.hover_thrust))


def both(pred: BilinearPredictor, horizon: int, **osqp):
    # Linear in the state: no projection of the predicted quaternion onto the unit sphere.
    bmpc = BilinearMPC(PARAMS, pred, QP, np.eye(4), BilinearMpcSettings(horizon=horizon, feedforward="flatness",
                                                                        unit_quaternion=False, **osqp))
    d = design_lqr(pred.A, pred.B, pred.C, QP, np.eye(4), pred.lifting.constant_column)
    lmpc = KoopmanMPC(PARAMS, pred.lifting, pred.A, pred.B, d.T, d.A_design, d.B_design, d.Q, d.R, d.P, d.K,
                      MpcSettings(horizon=horizon, block_from=horizon, **osqp))
    return bmpc, lmpc


def first_moves(controllers, x):
    out = []
    for c in controllers:
        c.reset(x.shape[0])
        c.preview(hover_reference(x.shape[0], 60, DT, PARAMS))
        out.append(c(x, hover_sample(x.shape[0])))
    return out


def test_first_move_equals_the_linear_mpc_without_limits(linear):
    e = np.zeros((3, 12))
    e[:, 0:3] = [[0.01, 0, 0], [0, -0.02, 0.01], [0.005, 0.005, -0.01]]
    e[:, 6:9] = [[0.0, 0.01, 0.0], [0.01, 0, 0.02], [0, 0, -0.01]]
    bmpc, lmpc = both(linear, 12)
    u_b, u_l = first_moves((bmpc, lmpc), perturb(hover_state(), e))
    assert bmpc.stats.unconstrained == 3 and lmpc.stats.unconstrained == 3
    np.testing.assert_allclose(u_b, u_l, rtol=0, atol=1e-9)
    assert np.max(np.abs(u_b - PARAMS.hover_thrust)) > 1e-3  # the offsets do move the inputs


def test_first_move_equals_the_linear_mpc_where_the_limits_bind(linear):
    e = np.zeros((2, 12))
    e[:, 0:3] = [[1.5, 0, 0], [0, -1.0, 1.0]]
    e[:, 6:9] = [[0.0, 0.5, 0.0], [0.4, 0, 0.3]]
    bmpc, lmpc = both(linear, 10, **TIGHT)
    u_b, u_l = first_moves((bmpc, lmpc), perturb(hover_state(), e))
    assert bmpc.stats.qp_solves == 2 and lmpc.stats.qp_solves == 2
    assert np.any(np.isclose(u_b, 0.0, atol=1e-9) | np.isclose(u_b, PARAMS.thrust_max, atol=1e-9))
    np.testing.assert_allclose(u_b, u_l, rtol=0, atol=1e-6)


def _bilinear_predictor(linear: BilinearPredictor, scale: float) -> BilinearPredictor:
    rng = np.random.default_rng(5)
    names = ["q_x", "q_y", "omega_x", "omega_y"]
    terms = Bilinear.from_names(linear.lifting, names, np.full(4, PARAMS.hover_thrust), input_quadratic=True)
    N = scale * rng.normal(size=(linear.lifting.dim, terms.n_columns))
    N[0] = 0.0  # the constant stays constant
    _, terms = terms.fitted(np.concatenate([linear.B, N], axis=1))
    return BilinearPredictor(linear.A, linear.B, linear.C, linear.lifting, terms)


def test_condensed_qp_is_the_gauss_newton_model_of_the_cost(linear):
    # The QP's prediction of the cost of a small correction dU against the cost along the true
    # re-lifted rollout of the bilinear model: equal to second order in dU (Gauss-Newton model).
    pred = _bilinear_predictor(linear, 1e-3)
    mpc = BilinearMPC(PARAMS, pred, QP, np.eye(4), BilinearMpcSettings(horizon=6, feedforward="flatness"))
    rng = np.random.default_rng(0)
    N = 6
    x0 = perturb(hover_state(), rng.normal(size=(1, 12)) * 0.05)
    x_ref = np.repeat(hover_state()[None, None], N + 1, axis=1)
    u_ref = np.full((1, N, 4), PARAMS.hover_thrust)
    u_bar = u_ref + 0.01 * rng.normal(size=(1, N, 4))
    L = np.repeat(error_factors(np.eye(STATE_DIM), np.sqrt(QP), np.array([1.0, 0, 0, 0]))[None, None], N + 1, axis=1)
    P = mpc._P_sqrt.T @ mpc._P_sqrt

    def cost(u):
        x, total = x0, 0.0
        for j in range(N):
            total += (u[0, j] - u_ref[0, j]) @ (u[0, j] - u_ref[0, j])
            x = mpc._step(x, u[:, j])
            r = (x - x_ref[:, j + 1])[0]
            total += r @ (P if j == N - 1 else L[0, j + 1].T @ L[0, j + 1]) @ r
        return total

    H, g, _ = mpc.condense(x0, x_ref, u_ref, u_bar, L)
    for eps in (1e-3, 1e-4):
        dU = eps * rng.normal(size=N * 4)
        change = cost(u_bar + dU.reshape(1, N, 4)) - cost(u_bar)
        assert abs(change - (g[0] @ dU + 0.5 * dU @ H[0] @ dU)) < 2e-2 * abs(change)


def test_error_factors_match_the_physical_state_map():
    C = np.zeros((STATE_DIM, 14))
    C[:, 1:] = np.eye(STATE_DIM)
    q = np.array([np.cos(0.3), 0.1, -0.2, np.sin(0.3)])
    q /= np.linalg.norm(q)
    np.testing.assert_allclose(error_factors(C, np.eye(12), q[None])[0], physical_state_map(C, q), atol=1e-15)


def test_limits_hold_from_large_offsets_on_a_bilinear_model(linear):
    pred = _bilinear_predictor(linear, 1e-4)
    mpc = BilinearMPC(PARAMS, pred, QP, np.eye(4), BilinearMpcSettings(horizon=10))
    rng = np.random.default_rng(1)
    x0 = perturb(hover_state(), sample_offsets(rng, 4, 1.0, 0.0, np.radians(40), 3.0))
    ref = hover_reference(4, 150, DT, PARAMS)
    x, u = simulate(PARAMS, mpc, ref, DT, x0=x0)
    assert mpc.stats.qp_solves > 0  # the limits did bind
    assert mpc.stats.max_bound_violation <= 1e-4  # OSQP's own plan, before any clipping
    assert np.all(u >= PARAMS.motor_thrust_min) and np.all(u <= PARAMS.thrust_max)
    assert np.all(np.isfinite(x))


def test_a_failed_solve_falls_back_to_the_plan_then_the_lqr(linear):
    mpc = BilinearMPC(PARAMS, linear, QP, np.eye(4), BilinearMpcSettings(horizon=5, max_iter=1, feedforward="flatness"))
    x = perturb(hover_state(), np.array([[2.0, 0, 0, 0, 0, 0, 0.6, 0, 0, 0, 0, 0]]))
    mpc.reset(1)
    mpc.preview(hover_reference(1, 20, DT, PARAMS))
    for _ in range(7):
        u = mpc(x, hover_sample(1))
        assert np.all((u >= 0) & (u <= PARAMS.thrust_max))
    assert mpc.stats.fallback_lqr >= 1 and mpc.stats.qp_solves >= 1


@pytest.mark.parametrize("key, value", [("horizon", 0), ("iterations", 0), ("feedforward", "physics"),
                                        ("eps_abs", -1.0)])
def test_bad_settings_name_their_key(key, value):
    with pytest.raises(ConfigError, match=key):
        BilinearMpcSettings(**{key: value}).validate()


def test_registered_under_its_name(linear):
    d = design_lqr(linear.A, linear.B, linear.C, QP, np.eye(4), linear.lifting.constant_column)
    # The builder reads the whole model file (ctx.model: the arrays of identify/model.npz).
    p = linear.lifting.dim
    fit = FitResult(linear.A, linear.B, "ls", np.ones(p + 4), 1.0, p + 4, np.zeros(p))
    lin = LinearModel(linear.A, linear.B, linear.C, linear.lifting, fit)
    none = replace(Bilinear.none(), u_offset=np.full(4, PARAMS.hover_thrust), N=np.zeros((p, 0)))
    model = KoopmanModel(predictor=lin, bilinear=none, control=lin, method="ls", relift_steps=None,
                         dt=DT, vehicle=PARAMS).to_arrays()
    ctx = ControllerContext(PARAMS, DT, linear.lifting, model, {"Q_physical": QP, "R": np.eye(4)})
    build = controller_builders({"bmpc": {"type": "bilinear_mpc", "horizon": 4}}, ctx)["bmpc"]
    assert isinstance(build(), BilinearMPC)
