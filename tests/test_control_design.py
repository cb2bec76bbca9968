"""LQR design in the lifted space: checked against closed forms, a second Riccati solver, the
Lyapunov cost of a gain, constructed (un)controllable systems and independent rotations."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from pipeline.control_design import (
    PHYSICAL_DIM,
    _schur_split,
    design_lqr,
    deviation_model,
    dlqr,
    kalman_rank,
    lifted_state_weight,
    pbh_report,
    physical_state_map,
)
from pipeline.errors import ConfigError, ModelError
from pipeline.figure_files import save_figure
from pipeline.plots import plot_spectrum
from pipeline.rotation import euler_to_quat
from pipeline.state import STATE_DIM, STATE_NAMES

Q_PAPER = 1e3 * np.eye(PHYSICAL_DIM)
R_PAPER = np.eye(4)


def _random_system(rng: np.random.Generator, n: int, m: int, radius: float):
    a = rng.normal(size=(n, n))
    a *= radius / np.max(np.abs(np.linalg.eigvals(a)))
    return a, rng.normal(size=(n, m))


def _state_lifted(rng: np.random.Generator, radius: float = 1.2):
    """z = [1, x(13)] with an affine term in the constant's column, exact constant row."""
    p = 1 + STATE_DIM
    a0, b0 = _random_system(rng, STATE_DIM, 4, radius)
    A = np.zeros((p, p))
    A[0, 0] = 1.0
    A[1:, 0] = rng.normal(size=STATE_DIM)
    A[1:, 1:] = a0
    B = np.vstack([np.zeros((1, 4)), b0])
    C = np.hstack([np.zeros((STATE_DIM, 1)), np.eye(STATE_DIM)])
    return A, B, C, ["1", *STATE_NAMES]


def _riccati_iteration(A, B, Q, R, steps=3000):
    """Value iteration of the finite-horizon Riccati recursion: an independent DARE solver."""
    P = np.zeros_like(Q)
    for _ in range(steps):
        P = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return P


# --------------------------------------------------------------------------------------------
# dlqr
# --------------------------------------------------------------------------------------------

def test_dlqr_matches_scipy_dare_and_riccati_iteration():
    rng = np.random.default_rng(0)
    A, B = _random_system(rng, 5, 2, 1.1)
    M = rng.normal(size=(5, 5))
    Q = M @ M.T
    R = np.diag([0.5, 2.0])
    res = dlqr(A, B, Q, R)
    P_ref = solve_discrete_are(A, B, Q, R)
    K_ref = np.linalg.solve(R + B.T @ P_ref @ B, B.T @ P_ref @ A)
    np.testing.assert_allclose(res.P, P_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.K, K_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.P, _riccati_iteration(A, B, Q, R), rtol=1e-8)
    np.testing.assert_allclose(np.sort_complex(res.closed_loop_eigenvalues),
                               np.sort_complex(np.linalg.eigvals(A - B @ res.K)), atol=1e-10)
    assert res.dare_residual < 1e-12


def test_dlqr_scalar_closed_form():
    a, b, q, r = 1.5, 0.4, 2.0, 0.5
    # a^2 P - P - a^2 b^2 P^2 / (r + b^2 P) + q = 0
    #   <=>  b^2 P^2 + (r (1 - a^2) - q b^2) P - q r = 0; the stabilising root is the positive one.
    lin = r * (1 - a * a) - q * b * b
    P = (-lin + np.sqrt(lin * lin + 4 * b * b * q * r)) / (2 * b * b)
    K = a * b * P / (r + b * b * P)
    res = dlqr([[a]], [[b]], [[q]], [[r]])
    assert res.P[0, 0] == pytest.approx(P, rel=1e-12)
    assert res.K[0, 0] == pytest.approx(K, rel=1e-12)
    assert res.closed_loop_eigenvalues[0] == pytest.approx(a - b * K, rel=1e-12)
    assert abs(a - b * K) < 1.0


def test_dlqr_stabilises_unstable_system_at_optimal_cost():
    rng = np.random.default_rng(1)
    A, B = _random_system(rng, 6, 2, 1.4)
    Q, R = np.eye(6), np.eye(2)
    res = dlqr(A, B, Q, R)
    Acl = A - B @ res.K
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0

    def cost_matrix(K):
        # J(x0) = x0^T P_K x0 for u = -K x: the Lyapunov equation of the closed loop.
        acl = A - B @ K
        return solve_discrete_lyapunov(acl.T, Q + K.T @ R @ K)

    np.testing.assert_allclose(cost_matrix(res.K), res.P, rtol=1e-8)
    x0 = rng.normal(size=6)
    best = x0 @ res.P @ x0
    for _ in range(5):
        K_other = res.K + 1e-2 * rng.normal(size=res.K.shape)
        assert np.max(np.abs(np.linalg.eigvals(A - B @ K_other))) < 1.0
        assert x0 @ cost_matrix(K_other) @ x0 > best


def test_dlqr_weight_errors_name_q_and_r():
    A, B = np.diag([1.2, 0.5]), np.array([[1.0], [1.0]])
    with pytest.raises(ConfigError, match="not positive semi-definite: min eigenvalue -0.03") as e:
        dlqr(A, B, np.diag([1.0, -0.03]), [[1.0]])
    assert e.value.key == "Q"
    with pytest.raises(ConfigError, match="not symmetric") as e:
        dlqr(A, B, [[1.0, 0.5], [0.0, 1.0]], [[1.0]])
    assert e.value.key == "Q"
    with pytest.raises(ConfigError, match="not positive definite") as e:
        dlqr(A, B, np.eye(2), [[0.0]])
    assert e.value.key == "R"
    with pytest.raises(ConfigError, match=r"expected shape \(1, 1\)") as e:
        dlqr(A, B, np.eye(2), np.eye(2))
    assert e.value.key == "R"
    with pytest.raises(ValueError, match="^B: "):
        dlqr(A, np.ones((3, 1)), np.eye(2), [[1.0]])
    with pytest.raises(ValueError, match="^A: "):
        dlqr(np.ones((2, 3)), B, np.eye(2), [[1.0]])


def test_design_weight_errors_name_q_and_r():
    A, B, C, _ = _state_lifted(np.random.default_rng(2))
    bad_q = Q_PAPER.copy()
    bad_q[4, 4] = -1.0
    with pytest.raises(ConfigError, match="not positive semi-definite") as e:
        design_lqr(A, B, C, bad_q, R_PAPER, 0)
    assert e.value.key == "Q"
    with pytest.raises(ConfigError, match="not positive definite") as e:
        design_lqr(A, B, C, Q_PAPER, -R_PAPER, 0)
    assert e.value.key == "R"
    with pytest.raises(ConfigError) as e:
        design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, tol=0.0)
    assert e.value.key == "tol"


# --------------------------------------------------------------------------------------------
# stabilisability / detectability
# --------------------------------------------------------------------------------------------

def _with_extra_mode(rng, lam: float, input_coupling: float):
    """z = [x(13), w]: a stable, controllable state block plus a mode w+ = lam w + b u
    that the state never sees (C has no column for it)."""
    a0, b0 = _random_system(rng, STATE_DIM, 4, 0.9)
    A = np.zeros((STATE_DIM + 1, STATE_DIM + 1))
    A[:STATE_DIM, :STATE_DIM] = a0
    A[-1, -1] = lam
    B = np.vstack([b0, input_coupling * rng.normal(size=(1, 4))])
    C = np.hstack([np.eye(STATE_DIM), np.zeros((STATE_DIM, 1))])
    return A, B, C, [*STATE_NAMES, "w"]


def test_unstabilisable_mode_is_named():
    A, B, C, names = _with_extra_mode(np.random.default_rng(3), 1.5, 0.0)
    modes = pbh_report(A, B, tol=1e-9)
    assert len(modes) == 1
    assert modes[0].eigenvalue == pytest.approx(1.5)
    assert not modes[0].controllable
    with pytest.raises(ModelError) as e:
        design_lqr(A, B, C, Q_PAPER, R_PAPER, None, 1e-9, names=names)
    msg = str(e.value)
    assert msg.startswith("model is not stabilisable: modes lambda=1.5000+0.0000j "
                          "(|lambda|=1.5000, PBH margin")
    assert "mostly 'w'" in msg and "\n" not in msg


def test_undetectable_mode_is_named():
    A, B, C, names = _with_extra_mode(np.random.default_rng(4), 1.2, 1.0)
    with pytest.raises(ModelError, match=r"^model is not detectable .* lambda=1\.2000\+0\.0000j"
                                         r" \(\|lambda\|=1\.2000, PBH margin .*mostly 'w'"):
        design_lqr(A, B, C, Q_PAPER, R_PAPER, None, 1e-9, names=names)


def test_pbh_flags_weak_mode_that_kalman_rank_misses():
    # The unstable mode's input coupling is 1e-6: a relative 1e-8 change of [A, B] makes it
    # exactly uncontrollable. Powers of 100 in the Kalman matrix hide that.
    A = np.diag([100.0, 0.5])
    B = np.array([[1e-6], [1.0]])
    tol = 1e-6
    assert kalman_rank(A, B, tol=tol).full_rank
    (mode,) = pbh_report(A, B, tol=tol)
    assert mode.eigenvalue == pytest.approx(100.0)
    assert mode.controllability < 1e-7
    assert not mode.controllable


def test_kalman_rank_false_alarm_that_pbh_clears():
    # Distinct eigenvalues and every mode driven by the input: controllable in exact
    # arithmetic, but the Kalman matrix is a 16 x 16 Vandermonde matrix.
    lams = np.linspace(0.5, 1.05, 16)
    A, B = np.diag(lams), np.ones((16, 1))
    tol = 1e-9
    kal = kalman_rank(A, B, tol=tol)
    assert kal.rank < 16
    modes = pbh_report(A, B, tol=tol, unstable_only=False)
    assert len(modes) == 16
    assert all(md.controllable for md in modes)
    assert min(md.controllability for md in modes) > 1e-4


def test_constant_observable_needs_deviation_model():
    rng = np.random.default_rng(5)
    A, B, C, names = _state_lifted(rng)
    Qz = lifted_state_weight(Q_PAPER, physical_state_map(C))
    with pytest.raises(ModelError):
        dlqr(A, B, Qz, R_PAPER)
    with pytest.raises(ModelError, match=r"not stabilisable: modes lambda=1\.0000\+0\.0000j .*"
                                         r"mostly '1'"):
        design_lqr(A, B, C, Q_PAPER, R_PAPER, None, names=names)

    A_d, B_d, T = deviation_model(A, B, 0)
    np.testing.assert_array_equal(A_d, A[1:, 1:])
    np.testing.assert_array_equal(B_d, B[1:])
    np.testing.assert_array_equal(T, np.eye(14)[1:])
    assert np.max(np.abs(np.linalg.eigvals(A_d - B_d @ dlqr(A_d, B_d, T @ Qz @ T.T,
                                                              R_PAPER).K))) < 1.0

    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, names=names)
    assert res.spectral_radius_closed < 1.0 < res.spectral_radius_open
    # The affine term cancels: the full affine model under u = u_ref - K T (z - z_ref)
    # returns to its equilibrium (z_ref, u_ref).
    u_ref = np.full(4, 0.3)
    x_ref = np.linalg.solve(np.eye(STATE_DIM) - A[1:, 1:], A[1:, 0] + B[1:] @ u_ref)
    z_ref = np.concatenate([[1.0], x_ref])
    z = z_ref + np.concatenate([[0.0], 0.1 * rng.normal(size=STATE_DIM)])
    for _ in range(400):
        z = A @ z + B @ (u_ref - res.lifted_gain @ (z - z_ref))
    np.testing.assert_allclose(z, z_ref, atol=1e-9)


def test_design_on_state_lifting_equals_physical_lqr():
    # A linear 12-state "physical" system in xi = [p, v, theta, omega], lifted exactly as
    # z = [1, p, v, q_w, q_vec, omega] with theta = 2 q_vec and q_w a stable mode nobody drives.
    rng = np.random.default_rng(6)
    F, H = _random_system(rng, PHYSICAL_DIM, 4, 1.15)
    S = np.diag([1.0] * 6 + [2.0] * 3 + [1.0] * 3)
    Si = np.linalg.inv(S)
    keep = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]   # state indices without q_w
    A = np.zeros((14, 14))
    A[0, 0] = 1.0
    A[1:, 0] = rng.normal(size=STATE_DIM)
    A[1 + 6, 1 + 6] = 0.5
    A[np.ix_([1 + k for k in keep], [1 + k for k in keep])] = Si @ F @ S
    B = np.zeros((14, 4))
    B[[1 + k for k in keep]] = Si @ H
    C = np.hstack([np.zeros((STATE_DIM, 1)), np.eye(STATE_DIM)])
    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0)
    K_phys = dlqr(F, H, Q_PAPER, R_PAPER).K
    np.testing.assert_allclose(res.K[:, keep], K_phys @ S, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.K[:, 6], 0.0, atol=1e-9)


def test_design_result_is_consistent_and_json_ready():
    A, B, C, names = _state_lifted(np.random.default_rng(7))
    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, 1e-9, names=names)
    assert res.K.shape == (4, 13) and res.lifted_gain.shape == (4, 14)
    np.testing.assert_allclose(np.sort_complex(res.eig_closed),
                               np.sort_complex(np.linalg.eigvals(res.A_design
                                                                 - res.B_design @ res.K)),
                               atol=1e-10)
    np.testing.assert_allclose(res.Q, res.T @ lifted_state_weight(Q_PAPER, physical_state_map(C))
                               @ res.T.T)
    rep = json.loads(json.dumps(res.report))
    assert rep["stabilizable"] and rep["detectable"]
    assert rep["constant_row_residual"] == 0.0
    assert rep["design_dim"] == 13 and rep["lifted_dim"] == 14
    assert all(md["abs"] >= 1.0 - 1e-9 for md in rep["marginal_modes"])
    margins = [md["controllability_margin"] for md in rep["least_controllable"]]
    assert margins == sorted(margins)
    assert res.dare_residual < 1e-9


# --------------------------------------------------------------------------------------------
# excluding uncontrollable marginal modes
# --------------------------------------------------------------------------------------------

def _rotation(theta: float) -> np.ndarray:
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


W_REAL = np.diag([1.0, 1.0005])
W_PAIR = np.block([[_rotation(0.3), np.zeros((2, 1))], [np.zeros((1, 2)), np.array([[1.0005]])]])


def _with_uncontrollable_block(rng, W: np.ndarray, coupling: float, rotate: bool):
    """z = [1, x(13), w(k)]: x+ = F x + E w + c + H u (controllable, unstable) and w+ = W w
    (no input, unseen by C); E = coupling * random. With ``rotate`` the non-constant
    coordinates are mixed by a random orthogonal U: z' = M z, M = diag(1, U).

    Returns A, B, C (of z'), M, and the blocks F, H, c (of z)."""
    k = W.shape[0]
    p = 1 + STATE_DIM + k
    x, w = slice(1, 1 + STATE_DIM), slice(1 + STATE_DIM, p)
    F, H = _random_system(rng, STATE_DIM, 4, 1.2)
    c = rng.normal(size=STATE_DIM)
    A = np.zeros((p, p))
    A[0, 0] = 1.0
    A[x, 0] = c
    A[x, x] = F
    A[x, w] = coupling * rng.normal(size=(STATE_DIM, k))
    A[w, w] = W
    B = np.zeros((p, 4))
    B[x] = H
    C = np.zeros((STATE_DIM, p))
    C[:, x] = np.eye(STATE_DIM)
    M = np.eye(p)
    if rotate:
        M[1:, 1:] = np.linalg.qr(rng.normal(size=(p - 1, p - 1)))[0]
    return M @ A @ M.T, M @ B, C @ M.T, M, F, H, c


def _pop_matches(values: np.ndarray, targets: np.ndarray, atol: float) -> np.ndarray:
    """Remove from ``values`` one entry within ``atol`` of each target (nearest first);
    returns the rest. Fails if some target has no match."""
    rest = list(np.asarray(values, dtype=complex))
    for lam in targets:
        i = int(np.argmin(np.abs(np.array(rest) - lam)))
        assert abs(rest[i] - lam) < atol, f"no eigenvalue near {lam}: {rest}"
        rest.pop(i)
    return np.array(rest)


def test_uncontrollable_marginal_modes_raise_by_default():
    A, B, C, *_ = _with_uncontrollable_block(np.random.default_rng(20), W_REAL, 0.5, False)
    names = ["1", *STATE_NAMES, "w0", "w1"]
    for kwargs in ({}, {"uncontrollable": "error"}):
        with pytest.raises(ModelError) as e:
            design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, names=names, **kwargs)
        msg = str(e.value)
        assert msg.startswith("model is not stabilisable: modes lambda=1.000")
        assert "lambda=1.0000+0.0000j (|lambda|=1.0000, PBH margin" in msg
        assert "lambda=1.0005+0.0000j (|lambda|=1.0005, PBH margin" in msg
        assert "mostly 'w0'" in msg and "mostly 'w1'" in msg and "\n" not in msg


@pytest.mark.parametrize("W", [W_REAL, W_PAIR], ids=["real", "conjugate_pair"])
def test_exclusion_stabilises_the_rest_and_shows_the_excluded_modes(W):
    rng = np.random.default_rng(21)
    A, B, C, M, _, _, c = _with_uncontrollable_block(rng, W, 0.5, True)
    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, uncontrollable="exclude")
    k = W.shape[0]
    q = A.shape[0] - 1
    assert res.K.shape == (4, q - k) and res.T.shape == (q - k, q + 1)
    np.testing.assert_allclose(res.T @ res.T.T, np.eye(q - k), atol=1e-12)

    # The deviation closed loop, assembled from the identified matrices and the lifted gain.
    closed = np.linalg.eigvals(A[1:, 1:] - B[1:] @ res.lifted_gain[:, 1:])
    w_eigs = np.linalg.eigvals(W)
    rest = _pop_matches(closed, w_eigs, atol=1e-8)
    assert len(rest) == q - k and np.max(np.abs(rest)) < 1.0 - 1e-6
    assert len(_pop_matches(res.eig_closed, closed, atol=1e-8)) == 0
    assert res.spectral_radius_closed == pytest.approx(1.0005, rel=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(res.A_design - res.B_design @ res.K))) < 1.0

    rep = json.loads(json.dumps(res.report))
    assert rep["uncontrollable"] == "exclude" and not rep["stabilizable"]
    assert rep["design_dim"] == q - k and rep["deviation_dim"] == q
    excluded = np.array([complex(*md["eigenvalue"]) for md in rep["excluded_modes"]])
    assert len(_pop_matches(excluded, w_eigs, atol=1e-8)) == 0
    assert all(md["controllability_margin"] < 1e-9 for md in rep["excluded_modes"])
    assert all(md["description"].startswith("lambda=") for md in rep["excluded_modes"])

    # The uncontrollable modes are not excited from w = 0, so the affine model returns to
    # its equilibrium under u = u_ref - K T (z - z_ref) although they stay in the spectrum.
    u_ref = np.full(4, 0.3)
    n_x = STATE_DIM
    F, H = (M.T @ A @ M)[1:1 + n_x, 1:1 + n_x], (M.T @ B)[1:1 + n_x]
    x_ref = np.linalg.solve(np.eye(n_x) - F, c + H @ u_ref)
    z_ref = M @ np.concatenate([[1.0], x_ref, np.zeros(k)])
    z = z_ref + M @ np.concatenate([[0.0], 0.1 * rng.normal(size=n_x), np.zeros(k)])
    for _ in range(400):
        z = A @ z + B @ (u_ref - res.lifted_gain @ (z - z_ref))
    np.testing.assert_allclose(z, z_ref, atol=1e-9)


def test_exclusion_gain_is_the_lqr_of_the_controllable_block():
    # Block diagonal before the rotation: the controllable block (F, H) and its weight are
    # known, so the lifted gain and cost must be those of the LQR of (F, H) alone.
    A, B, C, M, F, H, _ = _with_uncontrollable_block(np.random.default_rng(22), W_REAL, 0.0,
                                                     True)
    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, uncontrollable="exclude")
    # Physical deviations of x about hover at yaw 0: dtheta = 2 q_vec, q_w unweighted.
    S = np.zeros((PHYSICAL_DIM, STATE_DIM))
    S[np.arange(6), np.arange(6)] = 1.0
    S[6 + np.arange(3), 7 + np.arange(3)] = 2.0
    S[9 + np.arange(3), 10 + np.arange(3)] = 1.0
    Qx = S.T @ Q_PAPER @ S
    P_x = solve_discrete_are(F, H, Qx, R_PAPER)
    K_x = np.linalg.solve(R_PAPER + H.T @ P_x @ H, H.T @ P_x @ F)
    x = slice(1, 1 + STATE_DIM)
    K_lifted = np.zeros((4, A.shape[0]))
    K_lifted[:, x] = K_x
    P_lifted = np.zeros_like(A)
    P_lifted[x, x] = P_x
    np.testing.assert_allclose(res.lifted_gain, K_lifted @ M.T, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(res.T.T @ res.P @ res.T, M @ P_lifted @ M.T,
                               rtol=1e-7, atol=1e-6 * np.max(np.abs(P_x)))


def test_exclusion_checks_detectability_of_the_stabilisable_part():
    # Add a controllable unstable mode v (lambda 1.2) that the weight never sees.
    A0, B0, C0, *_ = _with_uncontrollable_block(np.random.default_rng(23), W_REAL, 0.5, False)
    p = A0.shape[0] + 1
    A = np.zeros((p, p))
    A[:-1, :-1] = A0
    A[-1, -1] = 1.2
    B = np.vstack([B0, np.ones((1, 4))])
    C = np.hstack([C0, np.zeros((STATE_DIM, 1))])
    with pytest.raises(ModelError, match=r"^stabilisable part of the model is not detectable "
                                         r"through the state weight Q: modes lambda=1\.2000"):
        design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, uncontrollable="exclude")


def test_exclusion_without_uncontrollable_modes_is_the_default_design():
    A, B, C, names = _state_lifted(np.random.default_rng(24))
    ref = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, names=names)
    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, names=names, uncontrollable="exclude")
    for field in ("K", "P", "T", "A_design", "B_design", "Q", "eig_closed"):
        np.testing.assert_array_equal(getattr(res, field), getattr(ref, field))
    assert res.report["excluded_modes"] == [] and ref.report["uncontrollable"] == "error"
    assert {**res.report, "uncontrollable": "error"} == ref.report


def test_schur_split_keeps_a_conjugate_pair_together():
    # One conjugate of an uncontrollable unit-circle pair judged controllable (a margin that
    # straddles tol): a real Schur form cannot split the pair, so both must lead.
    rng = np.random.default_rng(26)
    A = np.zeros((5, 5))
    A[:2, :2] = _rotation(0.4)
    A[2:, 2:] = _random_system(rng, 3, 1, 0.5)[0]
    U = np.linalg.qr(rng.normal(size=(5, 5)))[0]
    A = U @ A @ U.T
    B = U @ np.vstack([np.zeros((2, 1)), rng.normal(size=(3, 1))])
    modes = pbh_report(A, B, unstable_only=False)
    pair = [i for i, md in enumerate(modes) if md.marginal]
    assert len(pair) == 2 and not any(modes[i].controllable for i in pair)
    modes[pair[0]] = dataclasses.replace(modes[pair[0]], controllability=1.0)
    S, Z, drop = _schur_split(A, modes)
    np.testing.assert_array_equal(np.flatnonzero(drop), pair)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(S[:2, :2])),
                               np.sort_complex(np.exp([-0.4j, 0.4j])), atol=1e-12)
    np.testing.assert_allclose(Z @ S @ Z.T, A, atol=1e-12)


def test_unknown_uncontrollable_policy_is_a_config_error():
    A, B, C, _ = _state_lifted(np.random.default_rng(25))
    with pytest.raises(ConfigError) as e:
        design_lqr(A, B, C, Q_PAPER, R_PAPER, 0, uncontrollable="ignore")
    assert e.value.key == "uncontrollable"
    assert str(e.value) == "uncontrollable: unknown value 'ignore'; valid: error, exclude"


# --------------------------------------------------------------------------------------------
# weights on the lifted state
# --------------------------------------------------------------------------------------------

def _hand_lifting(x: np.ndarray) -> np.ndarray:
    """z = [1, x, sin(p), p] (20,): the state, a nonlinear observable and a duplicate of p."""
    return np.concatenate([[1.0], x, np.sin(x[:3]), x[:3]])


C_HAND = np.zeros((STATE_DIM, 20))
C_HAND[np.arange(STATE_DIM), 1 + np.arange(STATE_DIM)] = 1.0


def _hover(yaw: float) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[:3] = [0.5, -1.0, 2.0]
    x[6:10] = euler_to_quat(np.array([0.0, 0.0, yaw]))
    return x


def test_lifted_weight_sits_on_the_state_columns_only():
    rng = np.random.default_rng(8)
    M = rng.normal(size=(12, 12))
    Qz = lifted_state_weight(M @ M.T, physical_state_map(C_HAND))
    weighted = np.flatnonzero(np.any(Qz != 0.0, axis=0))
    q_w_column = 1 + 6
    np.testing.assert_array_equal(weighted, [k for k in range(1, 14) if k != q_w_column])
    np.testing.assert_array_equal(Qz, Qz.T)


def test_lifted_cost_equals_physical_cost():
    rng = np.random.default_rng(9)
    M = rng.normal(size=(12, 12))
    Qp = M @ M.T
    x_ref = _hover(0.0)
    Qz = lifted_state_weight(Qp, physical_state_map(C_HAND))
    # Translation, velocity and body-rate deviations: exact.
    for _ in range(5):
        d = np.concatenate([rng.normal(size=6), np.zeros(3), rng.normal(size=3)])
        x = x_ref.copy()
        x[:6] += d[:6]
        x[10:] += d[9:]
        e = _hand_lifting(x) - _hand_lifting(x_ref)
        assert e @ Qz @ e == pytest.approx(d @ Qp @ d, rel=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_attitude_deviation_is_small_angle_roll_pitch_yaw(yaw):
    rng = np.random.default_rng(10)
    x_ref = _hover(yaw)
    G = physical_state_map(C_HAND, q_ref=x_ref[6:10])
    errors = []
    for size in (1e-3, 1e-4):
        delta = size * rng.normal(size=3)
        x = x_ref.copy()
        x[6:10] = euler_to_quat(np.array([delta[0], delta[1], yaw + delta[2]]))
        d = G @ (_hand_lifting(x) - _hand_lifting(x_ref))
        np.testing.assert_allclose(d[[0, 1, 2, 3, 4, 5, 9, 10, 11]], 0.0, atol=1e-15)
        errors.append(np.linalg.norm(d[6:9] - delta) / np.linalg.norm(delta))
    # First-order exact: the relative error is O(angle), so 10x smaller angles -> ~10x smaller.
    assert errors[0] < 5e-3 and errors[1] < errors[0] / 5


def test_physical_state_map_rejects_bad_inputs():
    with pytest.raises(ValueError, match="^C: "):
        physical_state_map(np.zeros((12, 20)))
    with pytest.raises(ValueError, match="^q_ref: "):
        physical_state_map(C_HAND, q_ref=[1.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="^constant_column: "):
        deviation_model(np.eye(3), np.ones((3, 1)), 3)


# --------------------------------------------------------------------------------------------
# spectrum figure
# --------------------------------------------------------------------------------------------

def test_spectrum_figure_shows_every_eigenvalue_and_is_byte_identical(tmp_path):
    A, B, C, _ = _state_lifted(np.random.default_rng(11))
    res = design_lqr(A, B, C, Q_PAPER, R_PAPER, 0)
    outputs = []
    for run in ("a", "b"):
        fig = plot_spectrum(res.eig_open, res.eig_closed)
        open_ax, closed_ax = fig.axes[:2]
        for ax, eig in ((open_ax, res.eig_open), (closed_ax, res.eig_closed)):
            points = np.vstack([c.get_offsets() for c in ax.collections])
            assert len(points) == len(eig)
            np.testing.assert_allclose(np.sort_complex(points[:, 0] + 1j * points[:, 1]),
                                       np.sort_complex(eig))
        (tmp_path / run).mkdir()
        outputs.append(save_figure(fig, tmp_path / run / "spectrum"))
        if run == "a":
            # Crosses a second boundary, so a timestamp in either file would show up.
            time.sleep(1.05)
    (png_a, pdf_a), (png_b, pdf_b) = outputs
    assert png_a.read_bytes().startswith(b"\x89PNG") and pdf_a.read_bytes().startswith(b"%PDF")
    assert png_a.read_bytes() == png_b.read_bytes()
    assert pdf_a.read_bytes() == pdf_b.read_bytes()
