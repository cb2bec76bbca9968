"""Koopman regression (pipeline.regression) against independent truths.

Truths used: systems whose (A, B) we choose, a nonlinear system with a hand-derived finite
Koopman-invariant subspace, numpy's SVD-based lstsq, the errors-in-variables attenuation of
least squares, and the KKT conditions of the lasso.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.errors import ConfigError, DataError
from pipeline.regression import IDENTIFICATION_METHODS, FitParams, fit


def random_stable_system(rng: np.random.Generator, p: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """A with spectral radius 0.9 (random orthogonal eigenbasis), B standard normal."""
    q, _ = np.linalg.qr(rng.standard_normal((p, p)))
    a = q @ np.diag(rng.uniform(-0.9, 0.9, p)) @ q.T
    a *= 0.9 / np.abs(np.linalg.eigvals(a)).max()
    return a, rng.standard_normal((p, m))


def simulate_linear(
    a: np.ndarray, b: np.ndarray, rng: np.random.Generator, flights: int, steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Snapshots (z, z_next, u) of several flights of z+ = A z + B u with random inputs."""
    zs, zns, us = [], [], []
    for _ in range(flights):
        z = rng.standard_normal(a.shape[0])
        for _ in range(steps):
            u = rng.standard_normal(b.shape[1])
            zn = a @ z + b @ u
            zs.append(z), zns.append(zn), us.append(u)
            z = zn
    return np.array(zs), np.array(zns), np.array(us)


# x1+ = a x1, x2+ = b x2 + (a^2 - b) x1^2 + u: with z = [x1, x2, x1^2], (x1^2)+ = a^2 x1^2, so
# z+ = A z + B u exactly although x2+ is nonlinear in x1.
NL_A, NL_B = 0.9, 0.5
NL_LIFTED_A = np.array([[NL_A, 0.0, 0.0], [0.0, NL_B, NL_A**2 - NL_B], [0.0, 0.0, NL_A**2]])
NL_LIFTED_B = np.array([[0.0], [1.0], [0.0]])


def nonlinear_flights(rng: np.random.Generator, flights: int = 20, steps: int = 30) -> tuple[np.ndarray, ...]:
    """State trajectories (x, x_next, u, traj, step) of the nonlinear system above."""
    xs, xns, us, traj, step = [], [], [], [], []
    for f in range(flights):
        x = rng.uniform(-2.0, 2.0, 2)
        for k in range(steps):
            u = rng.uniform(-1.0, 1.0)
            xn = np.array([NL_A * x[0], NL_B * x[1] + (NL_A**2 - NL_B) * x[0] ** 2 + u])
            xs.append(x), xns.append(xn), us.append([u]), traj.append(f), step.append(k)
            x = xn
    return tuple(np.array(v) for v in (xs, xns, us, traj, step))


def lift_invariant(x: np.ndarray) -> np.ndarray:
    return np.column_stack([x[:, 0], x[:, 1], x[:, 0] ** 2])


def lift_redundant(x: np.ndarray) -> np.ndarray:
    """Paper-like redundancy: constant column, exact and rescaled duplicates, scales 1e-3..1e3."""
    x1, x2 = x[:, 0], x[:, 1]
    return np.column_stack([np.ones(len(x)), x1, 1e3 * x2, 1e-3 * x1**2, x1, x2])


def redundant_truth() -> np.ndarray:
    """Spectrum of the true dynamics on the invariant span {1, x1, x2, x1^2}."""
    return np.sort(np.abs(np.linalg.eigvals(NL_LIFTED_A)).tolist() + [1.0])


@pytest.mark.parametrize("method", ["ls", "tls", "l1"])
@pytest.mark.parametrize("accumulate", ["qr", "refined", "gram"])
def test_exact_recovery_of_random_linear_system(method: str, accumulate: str) -> None:
    rng = np.random.default_rng(1)
    a, b = random_stable_system(rng, 6, 2)
    z, zn, u = simulate_linear(a, b, rng, flights=10, steps=40)
    res = fit(z, zn, u, method, alpha=1e-12, accumulate=accumulate)
    tol = 1e-6 if accumulate == "gram" else 1e-9
    np.testing.assert_allclose(res.A, a, atol=tol)
    np.testing.assert_allclose(res.B, b, atol=tol)
    assert res.rank == 8 and res.info["warnings"] == []
    # D^T D carries the residual only to ~sqrt(eps) of the data's size.
    assert np.all(res.residual_rms < (1e-6 if accumulate == "gram" else 1e-11))


@pytest.mark.parametrize("method", IDENTIFICATION_METHODS.names())
def test_exact_recovery_of_nonlinear_system_with_invariant_lifting(method: str) -> None:
    x, xn, u, _, _ = nonlinear_flights(np.random.default_rng(2))
    res = fit(lift_invariant(x), lift_invariant(xn), u, method, alpha=1e-12)
    np.testing.assert_allclose(res.A, NL_LIFTED_A, atol=1e-8)
    np.testing.assert_allclose(res.B, NL_LIFTED_B, atol=1e-8)


@pytest.mark.parametrize("accumulate", ["qr", "refined", "gram"])
def test_ls_matches_numpy_lstsq(accumulate: str) -> None:
    rng = np.random.default_rng(3)
    m_snap, p, m = 3000, 7, 3
    # Columns of very different scale: the scaling must not change the LS solution.
    z = rng.standard_normal((m_snap, p)) * np.logspace(-3, 3, p)
    u = rng.standard_normal((m_snap, m))
    zn = np.tanh(z / np.logspace(-3, 3, p)) + 0.1 * rng.standard_normal((m_snap, p))
    omega = np.hstack([z, u])
    k_ref = np.linalg.lstsq(omega, zn, rcond=None)[0].T
    res = fit(z, zn, u, "ls", accumulate=accumulate)
    k = np.hstack([res.A, res.B])
    tol = 1e-7 if accumulate == "gram" else 1e-10
    assert np.linalg.norm(k - k_ref) <= tol * np.linalg.norm(k_ref)
    resid_ref = np.sqrt(np.mean((zn - omega @ k_ref.T) ** 2, axis=0))
    np.testing.assert_allclose(res.residual_rms, resid_ref, rtol=1e-8)
    scaled = omega / np.linalg.norm(omega, axis=0)
    np.testing.assert_allclose(res.singular_values, np.linalg.svd(scaled, compute_uv=False), rtol=1e-8)


@pytest.mark.parametrize("method", IDENTIFICATION_METHODS.names())
def test_gram_and_qr_agree_and_chunking_does_not_change_the_fit(method: str) -> None:
    rng = np.random.default_rng(4)
    a, b = random_stable_system(rng, 5, 2)
    z, zn, u = simulate_linear(a, b, rng, flights=8, steps=50)
    zn = zn + 1e-3 * rng.standard_normal(zn.shape)
    whole = fit(z, zn, u, method, chunk_size=len(z))
    k_whole = np.hstack([whole.A, whole.B])
    for kwargs in ({"chunk_size": 7}, {"chunk_size": 100}, {"accumulate": "gram", "chunk_size": 33}):
        part = fit(z, zn, u, method, **kwargs)
        tol = 1e-6 if "accumulate" in kwargs else 1e-11
        assert np.linalg.norm(np.hstack([part.A, part.B]) - k_whole) <= tol * np.linalg.norm(k_whole)


def ill_conditioned_regression(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z, z_next, u) whose column-scaled Omega has singular values from 1 down to 1e-12."""
    m_snap, p, m = 20_000, 6, 2
    left, _ = np.linalg.qr(rng.standard_normal((m_snap, p + m)))
    right, _ = np.linalg.qr(rng.standard_normal((p + m, p + m)))
    omega = (left * np.logspace(0, -12, p + m)) @ right.T * np.logspace(-2, 2, p + m)
    zn = omega @ rng.standard_normal((p + m, p)) + 1e-9 * rng.standard_normal((m_snap, p))
    return omega[:, :p], zn, omega[:, p:]


def test_refined_default_matches_qr_on_an_ill_conditioned_regressor() -> None:
    z, zn, u = ill_conditioned_regression(np.random.default_rng(21))
    omega = np.hstack([z, u])
    qr = fit(z, zn, u, "ls", rtol=1e-14, accumulate="qr")
    default = fit(z, zn, u, "ls", rtol=1e-14)
    gram = fit(z, zn, u, "ls", rtol=1e-14, accumulate="gram")
    assert default.info["accumulate"] == "refined"

    def gaps(res: object) -> tuple[float, float]:
        sv = np.max(np.abs(res.singular_values - qr.singular_values)) / qr.singular_values[0]
        k = np.hstack([res.A, res.B]) - np.hstack([qr.A, qr.B])
        return sv, np.linalg.norm(omega @ k.T) / np.linalg.norm(zn)

    # QR resolves every singular value to ~1e-15 of the largest, so the smallest (1e-12) are
    # kept and fitted; the refined Gram must agree with it to that level...
    assert qr.rank == default.rank == 8
    sv_gap, pred_gap = gaps(default)
    assert sv_gap < 1e-14 and pred_gap < 1e-12
    np.testing.assert_allclose(default.residual_rms, qr.residual_rms, rtol=1e-6)
    # ...which the plain Gram cannot (its floor is ~1e-7): the comparison has teeth.
    sv_gap, pred_gap = gaps(gram)
    assert gram.rank < 8 and sv_gap > 1e-10 and pred_gap > 1e-11


def test_refined_with_repeated_columns_matches_numpy_svd_and_lstsq() -> None:
    """The paper's lifting repeats columns (the constant, p, pdot): the refined default merges
    them and must still give QR-grade singular values and predictions, judged against NumPy's
    SVD of the column-scaled data and its lstsq, solvers that share no code with ours."""
    z, zn, u = ill_conditioned_regression(np.random.default_rng(24))
    z = np.hstack([np.ones((len(z), 1)), z, z[:, :2]])  # a constant and two repeated columns
    zn = np.hstack([np.ones((len(zn), 1)), zn, zn[:, :2]])
    omega = np.hstack([z, u])
    default = fit(z, zn, u, "ls", rtol=1e-14)
    scaled = omega / np.linalg.norm(omega, axis=0)
    sv = np.linalg.svd(scaled, compute_uv=False)
    q = omega.shape[1]
    # Two exactly repeated columns: two zero singular values, the rest as NumPy's SVD.
    assert default.rank == q - 2
    assert np.max(np.abs(default.singular_values[: q - 2] - sv[: q - 2])) < 1e-14 * sv[0]
    assert np.all(default.singular_values[q - 2 :] <= 1e-15 * sv[0])
    norms = np.linalg.norm(omega, axis=0)
    k_ref = (np.linalg.lstsq(scaled, zn, rcond=1e-14)[0] / norms[:, None]).T

    def pred_gap(res: object) -> float:
        k = np.hstack([res.A, res.B])
        return float(np.linalg.norm(omega @ (k - k_ref).T) / np.linalg.norm(zn))

    # As close to lstsq as the Householder QR path is (both ~1e-13 here).
    qr = fit(z, zn, u, "ls", rtol=1e-14, accumulate="qr")
    assert pred_gap(default) < max(10 * pred_gap(qr), 1e-14) and pred_gap(default) < 1e-12
    assert default.info["dependent"]["duplicates"] == [[1, 7], [2, 8]]


def test_refined_on_sampled_flow_data_matches_numpy_svd_and_lstsq() -> None:
    """Snapshots of a slow flow (dt = 0.01): z_next lies within ~dt of z column by column and
    the fit's residual is ~1e-8 of the data, the structure the refined route factors as
    ``[z, u, z_next - z]``. Singular values, predictions and residuals must still agree with
    NumPy's SVD and lstsq; the constant column's difference is exactly zero."""
    rng = np.random.default_rng(27)
    dt, steps, flights = 0.01, 400, 25
    rows = []
    for _ in range(flights):
        x = rng.uniform(-1.0, 1.0, 2)
        for _ in range(steps + 1):
            rows.append(x)
            x = x + dt * np.array([x[1], -x[0] - 0.3 * x[1] + 0.1 * x[0] ** 2])
    xs = np.array(rows).reshape(flights, steps + 1, 2)
    u = 1e-3 * rng.standard_normal((flights * steps, 1))

    def lift(x: np.ndarray) -> np.ndarray:
        return np.column_stack([np.ones(len(x)), x, x[:, 0] ** 2, x[:, 0] * x[:, 1], x[:, :1]])

    z = lift(xs[:, :-1].reshape(-1, 2))
    zn = lift(xs[:, 1:].reshape(-1, 2)) + 1e-8 * rng.standard_normal((len(z), 6))
    zn[:, 0] = 1.0
    omega = np.hstack([z, u])
    res = fit(z, zn, u, "ls", rtol=1e-14)
    scaled = omega / np.linalg.norm(omega, axis=0)
    sv = np.linalg.svd(scaled, compute_uv=False)
    q = omega.shape[1]
    assert res.rank == q - 1  # the repeated x1
    assert np.max(np.abs(res.singular_values[: q - 1] - sv[: q - 1])) < 1e-14 * sv[0]
    k_ref = np.linalg.lstsq(omega, zn, rcond=1e-14)[0]
    k = np.hstack([res.A, res.B])
    assert np.linalg.norm(omega @ (k.T - k_ref)) < 1e-12 * np.linalg.norm(zn)
    resid_ref = np.sqrt(np.mean((zn - omega @ k_ref) ** 2, axis=0))
    np.testing.assert_allclose(res.residual_rms[1:], resid_ref[1:], rtol=1e-6)
    assert res.residual_rms[0] < 1e-14


def test_columns_the_gram_calls_equal_but_that_differ_are_not_merged(monkeypatch: pytest.MonkeyPatch) -> None:
    import pipeline.regression as regression

    z, zn, u = ill_conditioned_regression(np.random.default_rng(25))
    z, zn = np.hstack([z, z[:, :1]]), np.hstack([zn, zn[:, :1]])
    z[12_345, -1] = np.nextafter(z[12_345, -1], np.inf)  # one unit in the last place
    merged_or_not = fit(z, zn, u, "ls", rtol=1e-14)
    monkeypatch.setattr(regression, "_equal_column_candidates", lambda scaled, norms: list(range(len(norms))))
    never_merged = fit(z, zn, u, "ls", rtol=1e-14)
    # The check found the difference and refined without merging: the very same bits.
    assert merged_or_not.A.tobytes() == never_merged.A.tobytes()
    assert merged_or_not.singular_values.tobytes() == never_merged.singular_values.tobytes()


def test_threaded_sums_are_bitwise_deterministic_and_agree_with_one_thread() -> None:
    """Over 2 x 32768 rows the Gram passes split the rows over torch's threads: the same
    thread count must give the same bits, another one the same model to rounding."""
    rng = np.random.default_rng(26)
    a, b = random_stable_system(rng, 6, 2)
    z, zn, u = simulate_linear(a, b, rng, flights=70, steps=1000)
    z, zn = np.hstack([z, z[:, :1]]), np.hstack([zn, zn[:, :1]])
    zn = zn + 1e-6 * rng.standard_normal(zn.shape)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        first, second = fit(z, zn, u, "ls"), fit(z, zn, u, "ls")
        torch.set_num_threads(1)
        single = fit(z, zn, u, "ls")
    finally:
        torch.set_num_threads(threads)
    assert first.A.tobytes() == second.A.tobytes() and first.B.tobytes() == second.B.tobytes()
    np.testing.assert_allclose(first.A, single.A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(first.singular_values, single.singular_values, rtol=1e-9, atol=1e-15)


def test_refined_chunking_and_well_conditioned_data() -> None:
    z, zn, u = ill_conditioned_regression(np.random.default_rng(22))
    whole = fit(z, zn, u, "ls", rtol=1e-14, chunk_size=len(z))
    part = fit(z, zn, u, "ls", rtol=1e-14, chunk_size=999)
    np.testing.assert_allclose(part.singular_values, whole.singular_values, rtol=1e-6, atol=1e-15)
    # Well conditioned: the plain Gram is accurate too, and both agree to rounding.
    rng = np.random.default_rng(23)
    z, u = rng.standard_normal((500, 3)), rng.standard_normal((500, 1))
    zn = z @ rng.standard_normal((3, 3)) + 0.1 * rng.standard_normal((500, 3))
    refined, gram = fit(z, zn, u, accumulate="refined"), fit(z, zn, u, accumulate="gram")
    np.testing.assert_allclose(refined.singular_values, gram.singular_values, rtol=1e-12)
    np.testing.assert_allclose(refined.A, gram.A, rtol=1e-10, atol=1e-12)


def test_fit_is_bitwise_deterministic_on_cpu() -> None:
    rng = np.random.default_rng(5)
    a, b = random_stable_system(rng, 5, 2)
    z, zn, u = simulate_linear(a, b, rng, flights=4, steps=60)
    zn = zn + 1e-2 * rng.standard_normal(zn.shape)
    for method in IDENTIFICATION_METHODS.names():
        first, second = fit(z, zn, u, method, chunk_size=50), fit(z, zn, u, method, chunk_size=50)
        assert first.A.tobytes() == second.A.tobytes() and first.B.tobytes() == second.B.tobytes()
        assert first.A.dtype == np.float64


def test_tls_is_less_biased_than_ls_under_errors_in_variables() -> None:
    """Noise on z and z_next: LS attenuates |eig(A)| towards 0, TLS corrects most of it."""
    th = 0.3
    a = 0.95 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    b = np.array([[1.0], [0.5]])
    true = 0.95
    ls_mag, tls_mag = [], []
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        z = rng.standard_normal((2000, 2))
        u = rng.standard_normal((2000, 1))
        zn = z @ a.T + u @ b.T
        z_obs = z + 0.3 * rng.standard_normal(z.shape)
        zn_obs = zn + 0.3 * rng.standard_normal(zn.shape)
        ls_mag.append(np.abs(np.linalg.eigvals(fit(z_obs, zn_obs, u, "ls").A)).mean())
        tls_mag.append(np.abs(np.linalg.eigvals(fit(z_obs, zn_obs, u, "tls").A)).mean())
    ls_bias, tls_bias = np.mean(ls_mag) - true, np.mean(tls_mag) - true
    # Attenuation 1 / (1 + sigma^2) = 0.92 predicts |eig| ~ 0.87 for LS.
    assert ls_bias < -0.05
    assert abs(tls_bias) < 0.5 * abs(ls_bias)


def test_l1_recovers_the_support_of_a_sparse_operator() -> None:
    rng = np.random.default_rng(6)
    m_snap, p, m = 2000, 8, 2
    k_true = rng.uniform(0.5, 1.5, (p, p + m)) * rng.choice([-1.0, 1.0], (p, p + m))
    k_true[rng.random((p, p + m)) < 0.7] = 0.0
    z, u = rng.standard_normal((m_snap, p)), rng.standard_normal((m_snap, m))
    zn = np.hstack([z, u]) @ k_true.T + 0.01 * rng.standard_normal((m_snap, p))
    res = fit(z, zn, u, "l1", alpha=0.02)
    k = np.hstack([res.A, res.B])
    np.testing.assert_array_equal(k != 0, k_true != 0)
    # Lasso shrinks each coefficient by ~alpha in scaled units (~0.05 here).
    np.testing.assert_allclose(k, k_true, atol=0.1)
    assert res.info["l1"]["converged"]
    assert res.info["l1"]["sparsity"] == pytest.approx(np.mean(k == 0))
    assert res.info["l1"]["nnz"] == np.count_nonzero(k)


def test_l1_solution_satisfies_the_lasso_kkt_conditions() -> None:
    """In scaled coordinates X^T (Y - X Theta) = alpha sign(Theta) on the support, |.| <= alpha off it."""
    rng = np.random.default_rng(7)
    z, u = rng.standard_normal((500, 4)) * [1.0, 10.0, 0.1, 3.0], rng.standard_normal((500, 1))
    zn = np.tanh(z) + 0.3 * rng.standard_normal((500, 4))
    alpha = 0.05
    res = fit(z, zn, u, "l1", alpha=alpha)
    omega = np.hstack([z, u])
    cx, cy = np.linalg.norm(omega, axis=0), np.linalg.norm(zn, axis=0)
    xs, ys = omega / cx, zn / cy
    theta = (np.hstack([res.A, res.B]) * cx / cy[:, None]).T
    corr = xs.T @ (ys - xs @ theta)
    on = theta != 0
    np.testing.assert_allclose(corr[on], alpha * np.sign(theta[on]), atol=1e-6)
    assert np.all(np.abs(corr[~on]) <= alpha * (1 + 1e-6))
    assert 0 < res.info["l1"]["nnz"] < theta.size


def test_l1_finishes_collinear_problems_by_solving_the_kkt_system_on_the_support() -> None:
    """Nearly collinear regressors make FISTA crawl; the support polish must still deliver the
    exact lasso solution (checked by its KKT conditions) within a small iteration budget."""
    rng = np.random.default_rng(16)
    base = rng.standard_normal((1000, 3))
    z = np.column_stack([base, base[:, 0] + 1e-2 * rng.standard_normal(1000)])
    u = rng.standard_normal((1000, 1))
    zn = z @ rng.standard_normal((4, 4)) + u @ rng.standard_normal((1, 4)) + 0.1 * rng.standard_normal((1000, 4))
    alpha = 0.01
    res = fit(z, zn, u, "l1", alpha=alpha, max_iter=1000)
    assert res.info["l1"]["converged"] and res.info["l1"]["polished"]
    assert_lasso_kkt(res, z, zn, u, alpha)


def test_l1_starts_from_zero_where_least_squares_is_far_from_the_lasso() -> None:
    """Two columns within 1e-9 of two others and noisy successors: least squares puts
    coefficients of ~1e7 on the weak directions, whose L1 norm FISTA would shrink only at their
    pace (2,000 steps left a duality gap of 7e5 and |A| ~ 9e6). Started where the gap is
    smaller, per output, the lasso is solved to its KKT conditions."""
    rng = np.random.default_rng(30)
    n = 3000
    base = rng.standard_normal((n, 3))
    z = np.column_stack([base, base[:, 0] + 1e-9 * rng.standard_normal(n),
                         base[:, 1] + 1e-9 * rng.standard_normal(n)])
    u = rng.standard_normal((n, 1))
    zn = z[:, :3] @ rng.standard_normal((3, 5)) + 0.3 * rng.standard_normal((n, 5))
    res = fit(z, zn, u, "l1", alpha=1e-2, max_iter=2000)
    assert res.info["l1"]["converged"], res.info["l1"]
    assert np.abs(res.A).max() < 10.0
    assert_lasso_kkt(res, z, zn, u, 1e-2)


def assert_lasso_kkt(res: object, z: np.ndarray, zn: np.ndarray, u: np.ndarray, alpha: float) -> None:
    """The lasso's optimality conditions on the column-scaled problem, from the data."""
    omega = np.hstack([z, u])
    cx, cy = np.linalg.norm(omega, axis=0), np.linalg.norm(zn, axis=0)
    theta = (np.hstack([res.A, res.B]) * cx / cy[:, None]).T
    corr = (omega / cx).T @ (zn / cy - (omega / cx) @ theta)
    on = theta != 0
    np.testing.assert_allclose(corr[on], alpha * np.sign(theta[on]), atol=1e-8)
    assert np.all(np.abs(corr[~on]) <= alpha * (1 + 1e-8))


def test_l1_on_a_redundant_lifting_converges_with_per_output_momentum() -> None:
    """A lifting like the paper's (a constant, exact duplicates, near-collinear products) with
    eleven outputs: one momentum and restart for all outputs let the slowest set the pace and
    needed 2,530 iterations; per-output momentum with the support polish needs 1,600."""
    rng = np.random.default_rng(2)
    n = 4000
    t = np.linspace(0, 40, n)
    base = np.column_stack([np.sin(t * w + ph) for w, ph in zip(rng.uniform(0.2, 2, 5), rng.uniform(0, 6, 5))])
    base += 1e-3 * rng.standard_normal(base.shape)
    z = np.column_stack([np.ones(n), base, base[:, :2], base[:, 0] * base[:, 1],
                         base[:, 0] + 1e-3 * base[:, 2] * base[:, 3]])
    u = 0.1 * rng.standard_normal((n, 1))
    p = z.shape[1]
    zn = (z @ (np.eye(p) + 0.01 * rng.standard_normal((p, p))).T + u @ rng.standard_normal((1, p))
          + 1e-4 * rng.standard_normal(z.shape))
    zn[:, 0] = 1.0
    res = fit(z, zn, u, "l1", alpha=1e-3, max_iter=2000)
    assert res.info["l1"]["converged"], res.info["l1"]
    assert_lasso_kkt(res, z, zn, u, 1e-3)


@pytest.mark.parametrize("method", IDENTIFICATION_METHODS.names())
@pytest.mark.parametrize("accumulate", ["qr", "refined", "gram"])
def test_redundant_observables_give_finite_consistent_models(method: str, accumulate: str) -> None:
    x, xn, u, _, _ = nonlinear_flights(np.random.default_rng(8))
    z, zn = lift_redundant(x), lift_redundant(xn)
    res = fit(z, zn, u, method, alpha=1e-9, accumulate=accumulate)
    assert np.all(np.isfinite(res.A)) and np.all(np.isfinite(res.B))
    assert np.isfinite(res.residual_rms).all() and np.isfinite(res.singular_values).all()
    # The data are exactly closed, so every method must still predict them.
    pred = z @ res.A.T + u @ res.B.T
    assert np.all(np.abs(pred - zn) <= 1e-6 * np.abs(zn).max(axis=0))
    assert res.rank == 5  # 7 columns of Omega, two duplicates
    warning = res.info["warnings"][0]
    assert "rank deficient: numerical rank 5 of q = 7" in warning
    assert "z[1]=z[4]" in warning and "z[2]=z[5]" in warning
    assert res.info["dependent"]["duplicates"] == [[1, 4], [2, 5]]
    assert res.info["dependent"]["other"] == []
    json.dumps(res.info, allow_nan=False)  # the identify stage stores it as JSON
    if method != "l1":
        # Minimum-norm solutions act as zero on the dependent directions: the spectrum is the
        # true one plus zeros.
        spectrum = np.sort(np.abs(np.linalg.eigvals(res.A)))
        np.testing.assert_allclose(spectrum[-4:], redundant_truth(), atol=1e-6)
        np.testing.assert_allclose(spectrum[:-4], 0.0, atol=1e-6)


def test_dependence_that_is_not_a_duplicate_is_named() -> None:
    rng = np.random.default_rng(9)
    z = rng.standard_normal((300, 4))
    z[:, 3] = z[:, 0] + 2.0 * z[:, 1]
    u = rng.standard_normal((300, 1))
    zn = np.tanh(z)
    res = fit(z, zn, u, "ls")
    assert res.rank == 4
    assert res.info["dependent"] == {"duplicates": [], "other": [0, 1, 3]}
    assert "other dependent directions involve z[0], z[1], z[3]" in res.info["warnings"][0]


def test_explicit_rank_truncates_and_reports() -> None:
    x, xn, u, _, _ = nonlinear_flights(np.random.default_rng(10))
    z, zn = lift_invariant(x), lift_invariant(xn)
    res = fit(z, zn, u, "ls", rank=2)
    assert res.rank == 2 and res.info["rank_requested"] == 2 and res.info["rank_numerical"] == 4
    assert res.info["warnings"] == []
    assert res.residual_rms.max() > 1e-3
    capped = fit(lift_redundant(x), lift_redundant(xn), u, "ls", rank=7)
    assert capped.rank == 5
    assert any("rank 7 requested" in w for w in capped.info["warnings"])


def near_collinear_tls_problem() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Omega = [x1, x1 + 1e-3 x2 | u] with z_next orthogonal to Omega: the smallest singular
    direction of [Omega, z_next] lies in Omega alone, so V22 = 0 at full rank."""
    rng = np.random.default_rng(11)
    basis, _ = np.linalg.qr(rng.standard_normal((400, 4)))
    z = np.column_stack([basis[:, 0], basis[:, 0] + 1e-3 * basis[:, 1]])
    zn = np.column_stack([basis[:, 3], basis[:, 3]])
    return z, zn, basis[:, 2:3]


def test_tls_with_singular_v22_raises_a_clear_data_error() -> None:
    z, zn, u = near_collinear_tls_problem()
    with pytest.raises(DataError, match=r"TLS failed: V22 is singular \(cond .*\); lower identify.rank or use method=ls"):
        fit(z, zn, u, "tls", rank=3)


def test_tls_lowers_an_ill_posed_rank_by_itself() -> None:
    """z = [x1, x1 + 1e-3 x2] with model error 0.1 in z_next: TLS at full rank explains the error
    with the 1e-3 direction and returns a huge eigenvalue; the well-posed rank 2 does not."""
    rng = np.random.default_rng(11)
    basis = 20.0 * np.linalg.qr(rng.standard_normal((400, 5)))[0]
    z = np.column_stack([basis[:, 0], basis[:, 0] + 1e-3 * basis[:, 1]])
    u = basis[:, 2:3]
    zn = np.column_stack([0.9 * z[:, 0] + 0.5 * u[:, 0] + 0.1 * basis[:, 3], 0.9 * z[:, 1] + 0.1 * basis[:, 4]])
    forced = fit(z, zn, u, "tls", rank=3)
    assert np.abs(np.linalg.eigvals(forced.A)).max() > 100.0
    assert any("not well posed" in w for w in forced.info["warnings"])
    res = fit(z, zn, u, "tls")
    assert res.rank == 2 and res.info["tls"]["rank_rtol"] == 3
    assert res.info["tls"]["well_posedness_ratio"] < 1.0
    assert any("tls: rank lowered from 3 to 2" in w for w in res.info["warnings"])
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(res.A)).max(), 0.9, atol=0.01)


def test_non_finite_data_names_flight_and_step() -> None:
    x, xn, u, traj, step = nonlinear_flights(np.random.default_rng(12), flights=5, steps=200)
    z, zn = lift_invariant(x), lift_invariant(xn)
    k = int(np.flatnonzero((traj == 3) & (step == 120))[0])
    zn[k, 1] = np.nan
    zn[k + 5, 0] = np.inf
    with pytest.raises(DataError, match=r"in z_next\[:, 1\] at flight 3 step 120$"):
        fit(z, zn, u, traj=traj, step=step, chunk_size=64)
    u_bad = u.copy()
    u_bad[4711 % len(u)] = -np.inf
    with pytest.raises(DataError, match=rf"-inf in u\[:, 0\] at snapshot {4711 % len(u)}$"):
        fit(lift_invariant(x), lift_invariant(xn), u_bad)


def test_unknown_method_lists_the_valid_ones() -> None:
    z, zn, u = np.zeros((10, 2)), np.zeros((10, 2)), np.zeros((10, 1))
    with pytest.raises(ConfigError) as err:
        fit(z, zn, u, "x")
    assert err.value.key == "method"
    assert err.value.message == "unknown method 'x'; valid: l1, ls, tls"


def test_cuda_request_without_cuda_is_a_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    z, zn, u = np.zeros((10, 2)), np.zeros((10, 2)), np.zeros((10, 1))
    # The pinned torch is a CPU build: the message says how to get a CUDA one.
    monkeypatch.setattr(torch.version, "cuda", None)
    with pytest.raises(ConfigError) as err:
        fit(z, zn, u, device="cuda")
    assert err.value.key == "device"
    assert "CPU-only build" in err.value.message and "--index-url https://download.pytorch.org/whl/" in err.value.message
    # A CUDA build on a machine without a usable GPU.
    monkeypatch.setattr(torch.version, "cuda", "12.6")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError) as err:
        fit(z, zn, u, device="cuda")
    assert err.value.message.startswith("CUDA requested but torch.cuda.is_available() is False")
    with pytest.raises(ConfigError, match="^device: unknown device 'tpu'"):
        fit(z, zn, u, device="tpu")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("rtol", -1e-3), ("rtol", 1.0), ("rtol", float("nan")), ("rank", 0), ("rank", 2.5),
        ("alpha", 0.0), ("alpha", float("inf")), ("max_iter", 0), ("max_iter", True),
        ("tol", -1.0), ("chunk_size", 0), ("accumulate", "svd"),
    ],
)
def test_invalid_parameters_raise_config_error_keyed_by_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError) as err:
        FitParams(**{field: value}).validate()
    assert err.value.key == field
    z, zn, u = np.zeros((10, 2)), np.zeros((10, 2)), np.zeros((10, 1))
    with pytest.raises(ConfigError, match=f"^{field}: "):
        fit(z, zn, u, **{field: value})


def test_rank_above_q_is_a_config_error() -> None:
    rng = np.random.default_rng(13)
    with pytest.raises(ConfigError, match=r"^rank: must be <= q = p \+ m = 3, got 4$"):
        fit(rng.standard_normal((20, 2)), rng.standard_normal((20, 2)), rng.standard_normal((20, 1)), rank=4)


def test_too_few_snapshots_is_a_data_error_naming_m_and_q() -> None:
    rng = np.random.default_rng(14)
    with pytest.raises(DataError, match=r"too few snapshots: M = 5 < q = p \+ m = 6"):
        fit(rng.standard_normal((5, 4)), rng.standard_normal((5, 4)), rng.standard_normal((5, 2)))


@pytest.mark.parametrize(
    ("shapes", "message"),
    [
        (((10, 2), (10, 3), (10, 1)), "z_next has shape"),
        (((10, 2), (10, 2), (9, 1)), "u has 9 snapshots but z has 10"),
        (((10,), (10,), (10, 1)), "z must be 2-D"),
    ],
)
def test_mismatched_shapes_are_data_errors(shapes: tuple, message: str) -> None:
    z, zn, u = (np.ones(s) for s in shapes)
    with pytest.raises(DataError, match=message):
        fit(z, zn, u)


@pytest.mark.parametrize("accumulate", ["qr", "refined", "gram"])
def test_overflowing_column_is_a_data_error(accumulate: str) -> None:
    rng = np.random.default_rng(15)
    z, zn, u = rng.standard_normal((50, 3)), rng.standard_normal((50, 3)), rng.standard_normal((50, 1))
    zn[:, 2] *= 1e200
    with pytest.raises(DataError, match=r"^z_next\[:, 2\] is too large for float64"):
        fit(z, zn, u, accumulate=accumulate)


def test_all_zero_regressors_are_a_data_error() -> None:
    with pytest.raises(DataError, match="all zeros"):
        fit(np.zeros((20, 2)), np.ones((20, 2)), np.zeros((20, 1)))
