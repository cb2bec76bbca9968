"""Koopman MPC: the condensed QP against the sparse one, against the LQR, limits, fallbacks."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from pipeline.control_design import design_lqr, dlqr
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.errors import ConfigError
from pipeline.lqr_control import KoopmanLQR, perturb
from pipeline.mpc import CondensedQP, KoopmanMPC, MpcSettings
from pipeline.observables import Lifting
from pipeline.state import STATE_DIM
from pipeline.trajectories import ReferenceSample, hover_reference

TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True,
         "adaptive_rho_interval": 25, "verbose": False}


def small_system(seed: int = 0, n: int = 3, m: int = 2):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    Q = np.diag(rng.uniform(0.5, 2.0, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    return A, B, Q, R


def sparse_qp(A, B, Q, R, P, N, xi0, D, lo, hi):
    """The MPC QP with the states kept as variables: w = [xi_1..xi_N, v_0..v_{N-1}]."""
    n, m = B.shape
    Qbar = sp.block_diag([Q] * (N - 1) + [P])
    Hw = 2.0 * sp.block_diag([Qbar, sp.kron(sp.eye(N), R)]).tocsc()
    # xi_{k+1} - A xi_k - B v_k = d_k  (xi_0 known)
    Ax = sp.eye(N * n) - sp.kron(sp.eye(N, k=-1), A)
    Au = -sp.kron(sp.eye(N), B)
    Aeq = sp.hstack([Ax, Au])
    beq = D.copy()
    beq[:n] += A @ xi0
    Abox = sp.hstack([sp.csc_matrix((N * m, N * n)), sp.eye(N * m)])
    Acon = sp.vstack([Aeq, Abox]).tocsc()
    l = np.concatenate([beq, lo])
    u = np.concatenate([beq, hi])
    return Hw, np.zeros(N * (n + m)), Acon, l, u


def osqp_solve(P, q, A, l, u):
    s = osqp.OSQP()
    s.setup(sp.triu(sp.csc_matrix(P)).tocsc(), q, sp.csc_matrix(A), l, u, **TIGHT)
    res = s.solve(raise_error=False)
    assert res.info.status == "solved"
    return res.x


@pytest.mark.parametrize("seed", [0, 1])
def test_condensed_qp_equals_the_sparse_one(seed: int):
    A, B, Q, R = small_system(seed)
    n, m, N = 3, 2, 6
    P = dlqr(A, B, Q, R).P
    qp = CondensedQP(A, B, Q, R, P, N)
    rng = np.random.default_rng(10 + seed)
    xi0 = rng.normal(size=n) * 3.0
    D = rng.normal(size=N * n) * 0.1
    g = qp.gradient(xi0[None], D[None])[0]
    # Same objective up to a constant: compare at random input sequences via the states.
    Hw, _, Acon, l_eq, _ = sparse_qp(A, B, Q, R, P, N, xi0, D, -np.inf * np.ones(N * m), np.inf * np.ones(N * m))
    Aeq = Acon[: N * n].toarray()
    for _ in range(3):
        V = rng.normal(size=N * m)
        X = np.linalg.solve(Aeq[:, : N * n], l_eq[: N * n] - Aeq[:, N * n:] @ V)
        w = np.concatenate([X, V])
        V0 = np.zeros(N * m)
        X0 = np.linalg.solve(Aeq[:, : N * n], l_eq[: N * n])
        w0 = np.concatenate([X0, V0])
        sparse_cost = 0.5 * w @ (Hw @ w) - 0.5 * w0 @ (Hw @ w0)
        condensed_cost = 0.5 * V @ qp.H @ V + g @ V
        assert condensed_cost == pytest.approx(sparse_cost, rel=1e-10)
    # Same minimiser with the box limits active.
    v_free = qp.unconstrained(g[None])[0]
    bound = 0.5 * np.max(np.abs(v_free))
    lo, hi = -bound * np.ones(N * m), bound * np.ones(N * m)
    v_condensed = osqp_solve(qp.H, g, sp.eye(N * m), lo, hi)
    w_sparse = osqp_solve(*sparse_qp(A, B, Q, R, P, N, xi0, D, lo, hi))
    active = np.sum(np.isclose(np.abs(v_condensed), bound, atol=1e-7))
    assert active >= 1
    np.testing.assert_allclose(v_condensed, w_sparse[N * n:], atol=1e-6 * bound)


@pytest.mark.parametrize("horizon", [1, 5, 30])
def test_first_move_with_dare_terminal_cost_is_the_lqr(horizon: int):
    A, B, Q, R = small_system(3, n=4, m=2)
    lqr = dlqr(A, B, Q, R)
    qp = CondensedQP(A, B, Q, R, lqr.P, horizon)
    xi0 = np.random.default_rng(4).normal(size=(5, 4))
    v = qp.unconstrained(qp.gradient(xi0, np.zeros((5, horizon * 4))))
    np.testing.assert_allclose(v[:, :2], -xi0 @ lqr.K.T, rtol=0, atol=1e-8 * np.abs(xi0 @ lqr.K.T).max())


def test_stage_terminal_cost_differs_from_the_lqr():
    """The check above can fail: with the stage weight as terminal cost a short horizon is not the LQR."""
    A, B, Q, R = small_system(3, n=4, m=2)
    lqr = dlqr(A, B, Q, R)
    qp = CondensedQP(A, B, Q, R, Q, 3)
    xi0 = np.random.default_rng(4).normal(size=(1, 4))
    v = qp.unconstrained(qp.gradient(xi0, np.zeros((1, 12))))
    assert np.max(np.abs(v[:, :2] + xi0 @ lqr.K.T)) > 1e-4


# -- the controller on a lifted model -----------------------------------------------------------

PARAMS = QuadrotorParams()
DT = 0.01


@pytest.fixture(scope="module")
def lifted():
    """A controllable lifted model on [1, x]: the hover linearisation padded into the lifted state."""
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    rng = np.random.default_rng(7)
    p = lifting.dim
    A = np.eye(p)
    # Position integrates velocity; velocity driven by attitude and thrust; attitude by rates.
    A[1:4, 4:7] += DT * np.eye(3)
    A[4:7, 8:11] += DT * 9.81 * np.array([[0, 2.0, 0], [-2.0, 0, 0], [0, 0, 0]])
    A[8:11, 11:14] += 0.5 * DT * np.eye(3)
    B = np.zeros((p, 4))
    B[6] = DT / PARAMS.mass
    mix = np.array([[-1, -1, 1, 1], [-1, 1, 1, -1], [-1, 1, -1, 1]], float)
    B[11:14] = DT * mix * np.array([0.086 / 2.5e-4, 0.086 / 2.32e-4, 0.013 / 3.738e-4])[:, None]
    A += 1e-4 * rng.normal(size=(p, p)) * (np.arange(p) > 0)
    A[0] = np.eye(p)[0]
    A[7, 7] = 0.5  # q_w: second order at hover, a decaying mode without input
    C = np.zeros((STATE_DIM, p))
    C[:, 1:] = np.eye(STATE_DIM)
    Qp = np.diag([1e3] * 3 + [3e2] * 3 + [3e3] * 3 + [3.0] * 3)
    design = design_lqr(A, B, C, Qp, np.eye(4), lifting.constant_column)
    return lifting, A, B, design


def make_mpc(lifted, **settings) -> KoopmanMPC:
    lifting, A, B, d = lifted
    return KoopmanMPC(PARAMS, lifting, A, B, d.T, d.A_design, d.B_design, d.Q, d.R, d.P, d.K,
                      MpcSettings(**{"model_residual": False, **settings}))


def hover_sample(n: int) -> ReferenceSample:
    x = np.repeat(hover_state()[None], n, axis=0)
    return ReferenceSample(x, np.zeros((n, 3)), np.full((n, 4), PARAMS.hover_thrust))


def start(controller, n: int, n_steps: int = 50) -> None:
    controller.reset(n)
    controller.preview(hover_reference(n, n_steps, DT, PARAMS))


def test_mpc_first_move_equals_the_koopman_lqr_at_hover(lifted):
    lifting, _, _, d = lifted
    errors = np.zeros((3, 12))
    errors[:, 0:3] = [[0.01, 0, 0], [0, -0.02, 0.01], [0.005, 0.005, -0.01]]
    errors[:, 6:9] = [[0.0, 0.01, 0.0], [0.01, 0, 0.02], [0, 0, -0.01]]
    x = perturb(hover_state(), errors)
    mpc = make_mpc(lifted, horizon=15)
    start(mpc, 3)
    u_mpc = mpc(x, hover_sample(3))
    u_lqr = KoopmanLQR(PARAMS, lifting, d.lifted_gain)(x, hover_sample(3))
    assert mpc.stats.unconstrained == 3 and mpc.stats.qp_solves == 0
    assert np.all((u_lqr > 0) & (u_lqr < PARAMS.thrust_max))  # limits inactive
    np.testing.assert_allclose(u_mpc, u_lqr, rtol=0, atol=1e-8)


def test_osqp_path_matches_the_exact_minimiser_when_limits_are_inactive(lifted):
    x = perturb(hover_state(), np.array([[0.01, 0, 0, 0, 0, 0, 0, 0.01, 0, 0, 0, 0]]))
    exact = make_mpc(lifted, horizon=10)
    start(exact, 1)
    iterative = make_mpc(lifted, horizon=10, shortcut=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True)
    start(iterative, 1)
    np.testing.assert_allclose(iterative(x, hover_sample(1)), exact(x, hover_sample(1)), atol=1e-6)
    assert iterative.stats.status == {"solved": 1}


def test_limits_are_never_violated_and_bind(lifted):
    rng = np.random.default_rng(0)
    e = np.zeros((8, 12))
    e[:, 0:3] = rng.normal(size=(8, 3)) * 2.0
    e[:, 6:9] = rng.normal(size=(8, 3)) * 0.8
    e[:, 9:12] = rng.normal(size=(8, 3)) * 4.0
    x = perturb(hover_state(), e)
    mpc = make_mpc(lifted, horizon=20)
    start(mpc, 8)
    u = mpc(x, hover_sample(8))
    assert mpc.stats.qp_solves >= 1, "the offsets should make the limits bind"
    assert np.all(u >= PARAMS.motor_thrust_min) and np.all(u <= PARAMS.thrust_max)
    plans = mpc._plan_u
    assert np.all(plans >= PARAMS.motor_thrust_min) and np.all(plans <= PARAMS.thrust_max)
    assert np.any(np.isclose(plans, PARAMS.thrust_max)) or np.any(np.isclose(plans, PARAMS.motor_thrust_min))
    assert mpc.stats.max_bound_violation <= 1e-3


def test_a_failed_solve_takes_the_shifted_plan_then_the_lqr(lifted, monkeypatch):
    lifting, _, _, d = lifted
    e = np.zeros((1, 12))
    e[0, 0:3] = [2.0, -1.0, 1.5]
    e[0, 9:12] = [3.0, -3.0, 2.0]
    x = perturb(hover_state(), e)
    # No previous plan: the first failure takes the clipped LQR.
    failing = make_mpc(lifted, horizon=10, max_iter=1)
    start(failing, 1)
    u = failing(x, hover_sample(1))
    assert failing.stats.fallback_lqr == 1 and failing.stats.status["maximum iterations reached"] == 1
    np.testing.assert_allclose(u, KoopmanLQR(PARAMS, lifting, d.lifted_gain)(x, hover_sample(1)), atol=1e-12)
    # With a plan: a failure applies its next move.
    mpc = make_mpc(lifted, horizon=10)
    start(mpc, 1)
    mpc(x, hover_sample(1))
    plan = mpc._plan_u[0].copy()
    assert mpc.stats.qp_solves == 1
    monkeypatch.setattr(mpc, "_solve", lambda *args: None)
    mpc.settings = MpcSettings(**{**mpc.settings.__dict__, "shortcut": False})
    for age in (1, 2):
        u = mpc(x, hover_sample(1))
        np.testing.assert_array_equal(u[0], np.clip(plan[age], 0.0, PARAMS.thrust_max))
    assert mpc.stats.fallback_plan == 2 and mpc.stats.fallback_lqr == 0


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="horizon"):
        MpcSettings(horizon=0).validate()
    with pytest.raises(ConfigError, match="terminal"):
        MpcSettings(terminal="none").validate()
    with pytest.raises(ConfigError, match="eps_abs"):
        MpcSettings(eps_abs=-1.0).validate()


def test_model_residual_enters_the_prediction(lifted):
    """With model_residual the first move is the condensed QP's with D = the model's residual on hover."""
    lifting, A, B, d = lifted
    z_h = lifting(hover_state()[None])[0]
    u_h = np.full(4, PARAMS.hover_thrust)
    # The model's affine term (constant column) set so that hover misses equilibrium by a little.
    A = A.copy()
    A[1:, 0] = (z_h - A @ z_h - B @ u_h)[1:] + A[1:, 0] + 1e-3 * np.random.default_rng(5).normal(size=A.shape[0] - 1)
    residual = d.T @ (A @ z_h + B @ u_h - z_h)
    assert 1e-4 < np.linalg.norm(residual) < 1e-2
    x = perturb(hover_state(), np.array([[0.01, 0, 0, 0, 0, 0, 0, 0.01, 0, 0, 0, 0]]))
    mpc = KoopmanMPC(PARAMS, lifting, A, B, d.T, d.A_design, d.B_design, d.Q, d.R, d.P, d.K,
                     MpcSettings(horizon=8, model_residual=True))
    start(mpc, 1)
    u = mpc(x, hover_sample(1))
    assert mpc.stats.unconstrained == 1
    xi0 = (lifting(x) - lifting(hover_state()[None])) @ d.T.T
    v = mpc.qp.unconstrained(mpc.qp.gradient(xi0, np.tile(residual, 8)[None]))
    np.testing.assert_allclose(u, u_h + v[:, :4], atol=1e-10)
    plain = make_mpc(lifted, horizon=8)
    start(plain, 1)
    assert np.max(np.abs(plain(x, hover_sample(1)) - u)) > 1e-6


def rollout_cost(A, B, Q, R, P, xi0, D, V, hold):
    """The MPC cost of the moves ``V`` (M m,) held ``hold`` steps each, by simulating the model."""
    n, m = B.shape
    moves = np.repeat(V.reshape(-1, m), hold, axis=0)
    xi, cost = xi0, 0.0
    for k, v in enumerate(moves):
        xi = A @ xi + B @ v + D[k * n:(k + 1) * n]
        cost += v @ R @ v + xi @ (P if k == len(moves) - 1 else Q) @ xi
    return cost


def test_move_blocking_qp_is_the_cost_of_the_held_moves():
    A, B, Q, R = small_system(5)
    n, m = B.shape
    P = dlqr(A, B, Q, R).P
    hold = (1, 1, 3, 3)
    qp = CondensedQP(A, B, Q, R, P, 8, hold)
    assert qp.H.shape == (8, 8) and qp.Fd.shape == (8, 8 * n)
    rng = np.random.default_rng(6)
    xi0, D = rng.normal(size=n), 0.1 * rng.normal(size=8 * n)
    g = qp.gradient(xi0[None], D[None])[0]
    base = rollout_cost(A, B, Q, R, P, xi0, D, np.zeros(8), hold)
    for _ in range(3):
        V = rng.normal(size=8)
        assert 0.5 * V @ qp.H @ V + g @ V == pytest.approx(rollout_cost(A, B, Q, R, P, xi0, D, V, hold) - base,
                                                          rel=1e-10)
    # Its minimiser beats every other held sequence, and each move is held as planned.
    best = qp.unconstrained(g[None])[0]
    for _ in range(5):
        other = best + 0.1 * rng.normal(size=8)
        assert rollout_cost(A, B, Q, R, P, xi0, D, other, hold) > rollout_cost(A, B, Q, R, P, xi0, D, best, hold)
    steps = qp.expand(best[None])[0]
    np.testing.assert_array_equal(steps[2], steps[4])
    assert steps.shape == (8, m) and not np.array_equal(steps[4], steps[5])
    # Bounds: each move's the tightest over the steps it is held.
    lo = rng.uniform(-2, -1, size=(1, 8, m))
    hi = rng.uniform(1, 2, size=(1, 8, m))
    lo_w, hi_w = qp.move_bounds(lo, hi)
    np.testing.assert_array_equal(lo_w[0, 4:6], lo[0, 2:5].max(axis=0))
    np.testing.assert_array_equal(hi_w[0, 6:8], hi[0, 5:8].min(axis=0))


def test_move_blocking_settings():
    assert MpcSettings(horizon=5, block_from=2, block_steps=4).hold() == (1, 1, 4, 4, 4)
    assert MpcSettings(horizon=3, block_from=7, block_steps=4).hold() == (1, 1, 1)
    for bad, key in (({"block_steps": 0}, "block_steps"), ({"block_from": -1}, "block_from")):
        with pytest.raises(ConfigError) as info:
            MpcSettings(**bad).validate()
        assert info.value.key == key
    with pytest.raises(ValueError, match="hold"):
        CondensedQP(*small_system(0), np.eye(3), 4, (1, 2))


def test_blocked_mpc_keeps_the_limits_and_frozen_flights_cost_nothing(lifted):
    rng = np.random.default_rng(0)
    e = np.zeros((8, 12))
    e[:, 0:3] = rng.normal(size=(8, 3)) * 2.0
    e[:, 9:12] = rng.normal(size=(8, 3)) * 4.0
    x = perturb(hover_state(), e)
    mpc = make_mpc(lifted, horizon=6, block_from=2, block_steps=5)
    start(mpc, 8)
    u = mpc(x, hover_sample(8))
    solves = mpc.stats.qp_solves
    assert solves >= 1 and mpc.qp.horizon == 22 and mpc._plan_u.shape == (8, 22, 4)
    assert np.all(u >= PARAMS.motor_thrust_min) and np.all(u <= PARAMS.thrust_max)
    plans = mpc._plan_u
    assert np.all(plans >= PARAMS.motor_thrust_min) and np.all(plans <= PARAMS.thrust_max)
    # Held moves: the plan repeats within a block.
    np.testing.assert_array_equal(plans[:, 2], plans[:, 6])
    # Frozen (diverged) flights: no solves and no counts for them.
    frozen = np.ones(8, dtype=bool)
    frozen[0] = False
    mpc.freeze(frozen)
    steps = mpc.stats.steps
    mpc(x, hover_sample(8))
    assert mpc.stats.steps == steps + 1 and mpc.stats.qp_solves <= solves + 1
