"""Recursive EDMDc and the LQR redesigned in flight, against independent truths: the batch fit of
the same snapshots (a second solver), a linear system whose input matrix changes at a known time,
python-control's DARE, and models that no gain can stabilise."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from pipeline.control_design import dlqr
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.observables import Lifting
from pipeline.online import (OnlineKoopmanLQR, OnlineSettings, RecursiveEDMDc, RecursiveSettings, Redesigner,
                             warm_dlqr)
from pipeline.regression import fit

REPO = Path(__file__).resolve().parent.parent


def _snapshots(n: int, p: int = 6, m: int = 3, noise: float = 1e-3, seed: int = 0):
    """A stable linear system ``z+ = A z + B u`` + noise, excited by random inputs, columns of
    very different scales (as lifted observables are)."""
    rng = np.random.default_rng(seed)
    A = np.diag(rng.uniform(0.5, 0.9, p)) + 0.01 * rng.normal(size=(p, p))
    B = rng.normal(size=(p, m))
    scale = np.logspace(-2, 2, p)
    z = np.zeros((n + 1, p))
    u = rng.normal(size=(n, m))
    for k in range(n):
        z[k + 1] = A @ z[k] + B @ u[k] + noise * rng.normal(size=p)
    S = np.diag(scale)
    # The same system in coordinates of different units: z' = S z.
    return (z[:-1] @ S, z[1:] @ S, u), S @ A @ np.linalg.inv(S), S @ B


def _exact(forgetting: float, mode: str = "directional", **kw) -> RecursiveSettings:
    return RecursiveSettings(forgetting=forgetting, mode=mode, min_excitation=0.0, reset_condition=math.inf, **kw)


@pytest.mark.parametrize("mode", ["directional", "exponential"])
def test_forgetting_one_equals_the_batch_least_squares_of_the_same_snapshots(mode):
    (z, z_next, u), _, _ = _snapshots(2000)
    phi = np.hstack([z, u])
    q, p = phi.shape[1], z.shape[1]
    scale_in, scale_out = np.sqrt(np.mean(phi**2, axis=0)), np.sqrt(np.mean(z_next**2, axis=0))
    start = q + 3
    rls = RecursiveEDMDc(q, p, _exact(1.0, mode), scale_in, scale_out, snapshots=(phi[:start], z_next[:start]))
    for k in range(start, len(phi)):
        assert rls.update(phi[k], z_next[k]) == "updated"
    batch = fit(z, z_next, u, "ls", accumulate="qr")
    K = rls.coefficients()
    ref = np.hstack([batch.A, batch.B])
    assert np.max(np.abs(K - ref)) <= 1e-8 * np.max(np.abs(ref))


def test_exponential_forgetting_equals_the_weighted_batch_least_squares():
    (z, z_next, u), _, _ = _snapshots(1500, seed=1)
    phi, lam = np.hstack([z, u]), 0.98
    q, p, start = phi.shape[1], z.shape[1], 12
    rls = RecursiveEDMDc(q, p, _exact(lam, "exponential"), snapshots=(phi[:start], z_next[:start]))
    for k in range(start, len(phi)):
        rls.update(phi[k], z_next[k])
    age = np.concatenate([np.full(start, len(phi) - start), np.arange(len(phi) - start - 1, -1, -1)])
    w = np.sqrt(lam**age)[:, None]
    ref = np.linalg.lstsq(phi * w, z_next * w, rcond=None)[0].T
    assert np.max(np.abs(rls.coefficients() - ref)) <= 1e-8 * np.max(np.abs(ref))


# Directional forgetting discounts one direction per snapshot: with the excitation spread over q
# directions its memory per direction is about q / (1 - lambda), and weakly excited directions
# (here A's, driven only through the state) keep their information longest; so it is given a
# smaller lambda and a looser tolerance: that is the price of not winding up.
@pytest.mark.parametrize("mode, lam, tol", [("directional", 0.9, 1e-2), ("exponential", 0.98, 1e-4)])
def test_a_linear_system_whose_input_matrix_changes_is_tracked_to_its_new_B(mode, lam, tol):
    rng = np.random.default_rng(3)
    p, m, n, change = 5, 2, 1600, 800
    A = np.diag(rng.uniform(0.6, 0.95, p))
    B1 = rng.normal(size=(p, m))
    B2 = B1 * np.array([0.6, 1.0]) + 0.3 * rng.normal(size=(p, m))  # a weaker motor and more
    rls = RecursiveEDMDc(p + m, p, _exact(lam, mode, prior_weight=1.0), prior=np.hstack([A, B1]) + 0.05)
    z = np.zeros(p)
    for k in range(n):
        u = rng.normal(size=m)
        z_next = A @ z + (B1 if k < change else B2) @ u + 1e-6 * rng.normal(size=p)
        rls.update(np.concatenate([z, u]), z_next)
        z = z_next
        if k == change - 1:
            before = rls.coefficients()
            assert np.linalg.norm(before[:, p:] - B1) < 1e-4 * np.linalg.norm(B1)
        if k == change + 20:
            assert np.linalg.norm(rls.coefficients()[:, p:] - B2) > 0.05 * np.linalg.norm(B2)  # not yet
    after = rls.coefficients()
    assert np.linalg.norm(after[:, p:] - B2) < tol * np.linalg.norm(B2)
    assert np.linalg.norm(after[:, :p] - A) < 100 * tol * np.linalg.norm(A)


def test_updates_without_excitation_leave_the_model_and_its_information_unchanged():
    (z, z_next, u), A, B = _snapshots(10, seed=2)
    phi0 = np.concatenate([z[3], u[3]])
    prior = np.hstack([A, B])
    wrong = z_next[3] + 1.0  # a target the model does not fit: any update would move it
    gated = RecursiveEDMDc(phi0.size, A.shape[0], RecursiveSettings(forgetting=0.99, min_excitation=1e-6), prior=prior)
    gated.update(phi0, z_next[3])
    K, R = gated.coefficients(), gated.factor
    for _ in range(500):
        assert gated.update(phi0 + 1e-9, wrong) == "unexcited"
    assert np.array_equal(gated.coefficients(), K) and np.array_equal(gated.factor, R)
    # Without the test the same stream moves the model; exponential forgetting also empties the
    # information of every direction the stream does not excite (wind-up), directional keeps it.
    v = np.linalg.svd(phi0[None])[2][-1]  # a direction orthogonal to the regressor
    infos = {}
    for mode in ("exponential", "directional"):
        ungated = RecursiveEDMDc(phi0.size, A.shape[0], _exact(0.99, mode), prior=prior)
        before = v @ ungated.information @ v
        for _ in range(500):
            ungated.update(phi0, wrong)
        assert not np.allclose(ungated.coefficients(), prior)
        infos[mode] = (v @ ungated.information @ v) / before
    assert infos["exponential"] < 0.01
    assert infos["directional"] == pytest.approx(1.0, rel=1e-6)


def test_the_change_per_update_is_bounded_and_the_outcome_says_so():
    (z, z_next, u), A, B = _snapshots(50, seed=4)
    prior = np.hstack([A, B]) * 0.5  # far from the data: unbounded updates would jump
    bound = 1e-3
    rls = RecursiveEDMDc(A.shape[0] + B.shape[1], A.shape[0], _exact(0.99, max_change=bound), prior=prior)
    free = RecursiveEDMDc(A.shape[0] + B.shape[1], A.shape[0], _exact(0.99), prior=prior)
    jumps = []
    for k in range(50):
        phi = np.concatenate([z[k], u[k]])
        before, free_before = rls.theta, free.theta
        outcome = rls.update(phi, z_next[k])
        free.update(phi, z_next[k])
        assert np.linalg.norm(rls.theta - before) <= bound * (1 + 1e-9)
        jumps.append(np.linalg.norm(free.theta - free_before))
        assert outcome in ("updated", "limited")
    assert rls.counts["limited"] > 0 and max(jumps) > 10 * bound


def test_resets_restore_the_prior_weight_around_the_current_estimate():
    (z, z_next, u), A, B = _snapshots(20, seed=5)
    prior = np.hstack([A, B])
    rls = RecursiveEDMDc(prior.shape[1], prior.shape[0], _exact(0.99, reset_error=1e-3, prior_weight=7.0),
                         prior=prior)
    phi = np.concatenate([z[1], u[1]])
    rls.update(phi, z_next[1] + 1.0)  # an abrupt change
    assert rls.counts["reset"] == 1
    assert np.allclose(rls.information, 7.0 * np.eye(prior.shape[1]))
    assert not np.allclose(rls.coefficients(), prior)  # the estimate kept what it learned


def test_non_finite_snapshots_are_skipped():
    rls = RecursiveEDMDc(3, 2, prior=np.ones((2, 3)))
    K = rls.coefficients()
    assert rls.update([1.0, np.nan, 0.0], [0.0, 0.0]) == "non_finite"
    assert rls.update([1.0, 2.0, 0.0], [np.inf, 0.0]) == "non_finite"
    assert np.array_equal(rls.coefficients(), K)


@pytest.mark.parametrize("key, value", [("forgetting", 0.0), ("forgetting", 1.5), ("mode", "both"),
                                        ("prior_weight", -1.0), ("min_excitation", -1.0), ("max_change", 0.0),
                                        ("reset_condition", 1.0), ("reset_error", -2.0)])
def test_bad_settings_name_their_key(key, value):
    with pytest.raises(ConfigError, match=f"^{key}:"):
        RecursiveSettings(**{key: value}).validate()


def test_online_settings_come_from_one_flat_option_and_reject_unknown_keys():
    s = OnlineSettings.from_config({"forgetting": 0.9, "redesign_every": 5, "max_change": ".inf"})
    assert s.recursive.forgetting == 0.9 and s.redesign_every == 5 and s.recursive.max_change == math.inf
    with pytest.raises(ConfigError, match="^forgeting:"):
        OnlineSettings.from_config({"forgeting": 0.9})
    with pytest.raises(ConfigError, match="^redesign_every:"):
        OnlineSettings.from_config({"redesign_every": 0}).validate()


def _plant(n: int = 6, seed: int = 7):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.01 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, 2))
    return A, B, np.eye(n), np.eye(2)


def test_warm_started_hewer_iteration_equals_the_dare_in_few_solves():
    A, B, Q, R = _plant()
    ref = dlqr(A, B, Q, R)
    K0 = dlqr(A * 1.001, B * 0.98, Q, R).K  # the gain of a nearby model
    K, P, solves = warm_dlqr(A, B, Q, R, K0)
    assert 1 <= solves <= 6
    assert np.max(np.abs(K - ref.K)) <= 1e-8 * np.max(np.abs(ref.K))
    assert np.max(np.abs(P - ref.P)) <= 1e-8 * np.max(np.abs(ref.P))
    # A warm start that does not stabilise falls back to the DARE.
    K, _, solves = warm_dlqr(A, B, Q, R, np.zeros_like(K0) if np.max(np.abs(np.linalg.eigvals(A))) >= 1 else None)
    assert solves == 0 and np.allclose(K, ref.K, rtol=1e-9, atol=1e-12)


def _redesigner(max_radius: float = 0.99999) -> Redesigner:
    # The lifting [1, x]: a constant and the 13 states, as the controllers' model.
    p = 14
    C = np.zeros((13, p))
    C[:, 1:] = np.eye(13)
    return Redesigner(C, 0, 1e3 * np.eye(12), np.eye(4), max_radius)


def _hover_like_model(seed: int = 8):
    """A lifted [1, x] model: position integrates velocity, velocity and rates driven by thrusts."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    A = np.eye(14)
    A[7, 7] = 0.99  # q_w: second order in the attitude, unweighted; kept off the unit circle
    A[1:4, 4:7] = dt * np.eye(3)
    A[4:7, 8:11] = dt * 9.81 * np.array([[0, 2, 0], [-2, 0, 0], [0, 0, 0]])
    A[8:11, 11:14] = 0.5 * dt * np.eye(3)
    B = np.zeros((14, 4))
    B[6] = dt / 0.5
    B[11:14] = dt * rng.normal(size=(3, 4))
    return A, B


def test_the_swap_refuses_a_model_no_gain_stabilises_and_keeps_the_last_good_design():
    A, B = _hover_like_model()
    redesigner = _redesigner()
    good, reason, _ = redesigner.design(A, B, None)
    assert good is not None and reason == "" and good.radius < 1
    # An unstable mode the inputs cannot reach.
    bad_A = A.copy()
    bad_A[7, 7] = 1.05
    bad_B = B.copy()
    bad_B[7] = 0.0
    bad_A[7, :7] = bad_A[7, 8:] = 0.0
    bad_A[:7, 7] = bad_A[8:, 7] = 0.0
    design, reason, _ = redesigner.design(bad_A, bad_B, good.K)
    assert design is None and reason == "no stabilising DARE solution"
    design, reason, _ = redesigner.design(A * np.nan, B, good.K)
    assert design is None and reason == "non-finite model"
    # A bound below what the design reaches refuses it too.
    strict = _redesigner(max_radius=good.radius - 1e-6)
    design, reason, _ = strict.design(A, B, good.K)
    assert design is None and reason == "closed-loop spectral radius above the bound"


def test_the_controller_option_and_the_settings_defaults_agree():
    """stress.online flies online_lqr with the settings' defaults: they must be the YAML's values."""
    option = OmegaConf.to_container(OmegaConf.load(REPO / "conf/controller/online_lqr.yaml"))["online_lqr"]
    option = {k: v for k, v in option.items() if k != "type"}
    assert OnlineSettings.from_config(option) == OnlineSettings()


def test_the_controller_keeps_its_last_good_design_when_the_estimate_has_none():
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}], dedup=True, frame="heading")
    A, B = _hover_like_model()
    C = np.zeros((13, 14))
    C[:, 1:] = np.eye(13)
    ctrl = OnlineKoopmanLQR(QuadrotorParams(), lifting, A, B, C, 1e3 * np.eye(12), np.eye(4), OnlineSettings())
    ctrl.reset(2)
    good = ctrl.designs[0]
    bad_A, bad_B = A.copy(), B.copy()
    bad_A[7] = 0.0
    bad_A[:, 7] = 0.0
    bad_A[7, 7] = 1.05  # unstable, and no input reaches it
    bad_B[7] = 0.0
    ctrl.models[0] = RecursiveEDMDc(18, 14, prior=np.hstack([bad_A, bad_B]))
    ctrl._redesign(np.array([0, 1]), 10)
    assert ctrl.stats.refused == 1 and ctrl.stats.refusals == {"no stabilising DARE solution": 1}
    assert ctrl._pending[0] is None and ctrl.designs[0] is good  # the last good design flies on
    assert ctrl._pending[1] is not None  # the other vehicle's estimate is fine: swapped after apply_after
