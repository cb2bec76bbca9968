"""Property-based checks (hypothesis): invariants of the vehicle model and of least squares."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pipeline.dynamics import QuadrotorParams, hover_state, rk4_step, state_derivative
from pipeline.regression import fit
from pipeline.rotation import quat_multiply

P = QuadrotorParams()
# Derandomised: CI draws the same examples every run (explore more with --hypothesis-seed).
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)


def _finite(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


def _vectors(n: int, bound: float) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, (n,), elements=_finite(-bound, bound))


#: Unit quaternions from 4 components, none near the origin (where the direction is undefined).
unit_quaternions = _vectors(4, 1.0).filter(lambda q: np.linalg.norm(q) > 0.2).map(
    lambda q: q / np.linalg.norm(q)
)
thrusts = hnp.arrays(np.float64, (4,), elements=_finite(0.0, P.thrust_max))


@st.composite
def states(draw: st.DrawFn) -> np.ndarray:
    """A state (13,) with a unit quaternion; rates up to 10 rad/s make RK4 visibly non-norm-preserving."""
    return np.concatenate([draw(_vectors(3, 10.0)), draw(_vectors(3, 5.0)), draw(unit_quaternions),
                           draw(_vectors(3, 10.0))])


def _yaw_rotate(x: np.ndarray, yaw: float) -> np.ndarray:
    """The state seen in a world frame turned by ``yaw`` about +z (body rates are unchanged)."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    q_yaw = np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])
    out = x.copy()
    out[..., 0:3] = x[..., 0:3] @ rz.T
    out[..., 3:6] = x[..., 3:6] @ rz.T
    out[..., 6:10] = quat_multiply(q_yaw, x[..., 6:10])
    return out


@SETTINGS
@given(x=states(), u=thrusts, dt=_finite(1e-4, 0.05))
def test_rk4_step_keeps_the_quaternion_unit(x: np.ndarray, u: np.ndarray, dt: float) -> None:
    new = rk4_step(x[None], u[None], P, dt)[0]
    assert np.all(np.isfinite(new))
    assert abs(np.linalg.norm(new[6:10]) - 1.0) < 1e-13


@SETTINGS
@given(x=states(), u=thrusts)
def test_vector_field_is_tangent_to_the_unit_quaternions(x: np.ndarray, u: np.ndarray) -> None:
    """d|q|^2/dt = 2 q . qdot = 0 for qdot = q (x) [0, omega] / 2, whatever omega."""
    qdot = state_derivative(x[None], u[None], P)[0, 6:10]
    assert abs(np.dot(x[6:10], qdot)) <= 1e-12 * (1.0 + np.linalg.norm(qdot))


@SETTINGS
@given(position=_vectors(3, 100.0), yaw=_finite(-4 * math.pi, 4 * math.pi))
def test_hover_stays_put_at_any_yaw_and_position(position: np.ndarray, yaw: float) -> None:
    x0 = hover_state(position, yaw)
    u = np.full((1, 4), P.hover_thrust)
    np.testing.assert_allclose(state_derivative(x0[None], u, P)[0], 0.0, atol=1e-12)
    x = x0[None]
    for _ in range(50):
        x = rk4_step(x, u, P, 0.01)
    np.testing.assert_allclose(x[0], x0, rtol=0.0, atol=1e-12 * (1.0 + np.abs(x0).max()))


@SETTINGS
@given(x=states(), u=thrusts, yaw=_finite(-math.pi, math.pi))
def test_vector_field_commutes_with_a_world_yaw_rotation(x: np.ndarray, u: np.ndarray,
                                                         yaw: float) -> None:
    """Gravity is along world z, so turning the world about z turns the motion with it:
    f(Y x, u) = Y f(x, u) (position/velocity rates rotate, qdot is left-multiplied by q_yaw)."""
    rotated = state_derivative(_yaw_rotate(x, yaw)[None], u[None], P)[0]
    expected = _yaw_rotate(state_derivative(x[None], u[None], P)[0], yaw)
    scale = 1.0 + np.abs(expected).max()
    np.testing.assert_allclose(rotated, expected, rtol=0.0, atol=1e-12 * scale)
    step = rk4_step(_yaw_rotate(x, yaw)[None], u[None], P, 0.01)[0]
    np.testing.assert_allclose(step, _yaw_rotate(rk4_step(x[None], u[None], P, 0.01)[0], yaw),
                               rtol=0.0, atol=1e-12 * (1.0 + np.abs(step).max()))


@st.composite
def regressions(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A well-posed regression problem: M snapshots of p lifted states and m inputs."""
    p = draw(st.integers(1, 8))
    m = draw(st.integers(1, 4))
    n = draw(st.integers(p + m + 2, 80))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = 10.0 ** rng.uniform(-2, 2, size=p + m)  # columns in unrelated units
    z = rng.normal(size=(n, p)) * scale[:p]
    u = rng.normal(size=(n, m)) * scale[p:]
    noise = draw(st.sampled_from([0.0, 1e-3, 1.0]))
    z_next = z @ rng.normal(size=(p, p)) + u @ rng.normal(size=(m, p)) + noise * rng.normal(size=(n, p))
    return z, z_next, u


@SETTINGS
@given(problem=regressions(), seed=st.integers(0, 2**32 - 1))
def test_least_squares_does_not_depend_on_snapshot_order(problem, seed: int) -> None:
    z, z_next, u = problem
    order = np.random.default_rng(seed).permutation(len(z))
    a = fit(z, z_next, u, "ls")
    b = fit(z[order], z_next[order], u[order], "ls")
    for name in ("A", "B"):
        first, second = getattr(a, name), getattr(b, name)
        assert np.abs(first - second).max() <= 1e-10 * (1.0 + np.abs(first).max()), name


@SETTINGS
@given(problem=regressions())
def test_least_squares_residual_is_orthogonal_to_the_regressors(problem) -> None:
    """Normal equations: Omega^T (Y - Omega Theta) = 0 with Omega = [z, u], Y = z_next."""
    z, z_next, u = problem
    result = fit(z, z_next, u, "ls")
    omega = np.hstack([z, u])
    residual = z_next - z @ result.A.T - u @ result.B.T
    # Column by column: each regressor's inner product with each residual, against the product
    # of their norms, plus what rounding of an exact fit leaves (relative to the data's size).
    inner = np.abs(omega.T @ residual)
    col = np.linalg.norm(omega, axis=0)
    bound = np.outer(col, np.linalg.norm(residual, axis=0))
    rounding = np.outer(col, np.linalg.norm(z_next, axis=0))
    assert np.all(inner <= 1e-9 * bound + 1e-11 * rounding)
