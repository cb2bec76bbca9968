"""Koopman-LQR and the local (hover) LQR flying the nonlinear simulator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from pipeline import regression, trajectories
from pipeline.control_design import design_lqr
from pipeline.controllers import Excitation, GeometricPD
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.lqr_control import (
    KoopmanLQR, LocalLQR, hover_linearization, perturb, sample_offsets, state_error,
)
from pipeline.observables import Lifting, paper_observables
from pipeline.simulation import simulate
from pipeline.trajectories import Reference, sample_references

PARAMS = QuadrotorParams()
DT = 0.01
Q_PHYS = 1e3 * np.eye(12)
R_IN = np.eye(4)
# The bounds on the initial offset from hover.
BOUNDS = dict(position=1.0, velocity=0.0, attitude=np.radians(30.0), angular_velocity=2.0)


def hover_reference(n: int, steps: int) -> Reference:
    return trajectories.hover_reference(n, steps, DT, PARAMS)


def test_state_error_inverts_perturb_to_first_order():
    rng = np.random.default_rng(0)
    e = 1e-4 * rng.normal(size=(20, 12))
    x = perturb(hover_state(), e)
    np.testing.assert_allclose(state_error(x, np.broadcast_to(hover_state(), x.shape)), e, atol=1e-11)
    # q and -q are one attitude: the error does not see the sign.
    flipped = x.copy()
    flipped[:, 6:10] *= -1
    np.testing.assert_allclose(state_error(flipped, np.broadcast_to(hover_state(), x.shape)), e, atol=1e-11)


def test_hover_linearization_matches_the_exponential_of_the_analytic_jacobian():
    """Second route: continuous-time Jacobian by hand, discretised exactly with expm."""
    m, g, l, c = PARAMS.mass, PARAMS.gravity, PARAMS.arm_length, PARAMS.c_tau
    J = np.array(PARAMS.inertia)
    Ac = np.zeros((12, 12))
    Ac[0:3, 3:6] = np.eye(3)
    Ac[3, 7], Ac[4, 6] = g, -g           # small tilt about y accelerates +x; about x, -y
    Ac[6:9, 9:12] = np.eye(3)            # dtheta' = omega (body rotation vector)
    Bc = np.zeros((12, 4))
    Bc[5] = 1.0 / m
    Bc[9] = l * np.array([-1, -1, 1, 1]) / J[0]
    Bc[10] = l * np.array([-1, 1, 1, -1]) / J[1]
    Bc[11] = c * np.array([-1, 1, -1, 1]) / J[2]
    block = expm(np.block([[Ac, Bc], [np.zeros((4, 16))]]) * DT)
    A, B = hover_linearization(PARAMS, DT)
    np.testing.assert_allclose(A, block[:12, :12], atol=1e-8)
    np.testing.assert_allclose(B, block[:12, 12:], atol=1e-8)


def test_local_lqr_recovers_hover_from_random_offsets_within_motor_limits():
    n, steps = 100, 1000
    x0 = perturb(hover_state(), sample_offsets(np.random.default_rng(1), n, **BOUNDS))
    x, u = simulate(PARAMS, LocalLQR(PARAMS, DT, Q_PHYS, R_IN), hover_reference(n, steps), DT, x0=x0)
    err = state_error(x[:, -1], np.broadcast_to(hover_state(), (n, 13)))
    assert np.linalg.norm(err[:, 0:3], axis=1).max() < 0.02
    assert np.degrees(np.linalg.norm(err[:, 6:9], axis=1)).max() < 1.0
    assert u.min() >= PARAMS.motor_thrust_min and u.max() <= PARAMS.thrust_max


@pytest.fixture(scope="module")
def koopman():
    """A model identified from excited PD helices, and its lifted LQR design."""
    rng = np.random.default_rng(5)
    ref = sample_references("helix", 6, rng, duration=12.0, dt=DT, params=PARAMS)
    x, u = simulate(PARAMS, GeometricPD(PARAMS), ref, DT, excitation=Excitation(0.05, 5), rng=rng)
    lifting = Lifting.from_config(paper_observables(), dedup=True)
    z = lifting(x)
    fit = regression.fit(z[:, :-1].reshape(-1, lifting.dim), z[:, 1:].reshape(-1, lifting.dim),
                         u.reshape(-1, 4), "ls")
    design = design_lqr(fit.A, fit.B, lifting.C, Q_PHYS, R_IN, lifting.constant_column)
    return lifting, design


def test_koopman_lqr_closed_loop_of_the_model_is_schur_stable(koopman):
    _, design = koopman
    assert design.spectral_radius_closed < 1.0
    assert np.max(np.abs(np.linalg.eigvals(design.A_design - design.B_design @ design.K))) < 1.0


def test_koopman_lqr_recovers_hover_from_random_offsets(koopman):
    lifting, design = koopman
    n, steps = 100, 1000
    x0 = perturb(hover_state(), sample_offsets(np.random.default_rng(2), n, **BOUNDS))
    x, u = simulate(PARAMS, KoopmanLQR(PARAMS, lifting, design.lifted_gain), hover_reference(n, steps),
                    DT, x0=x0)
    err = state_error(x[:, -1], np.broadcast_to(hover_state(), (n, 13)))
    assert np.linalg.norm(err[:, 0:3], axis=1).max() < 0.05
    assert np.degrees(np.linalg.norm(err[:, 6:9], axis=1)).max() < 3.0
    assert u.min() >= PARAMS.motor_thrust_min and u.max() <= PARAMS.thrust_max


def test_koopman_lqr_tracks_a_held_out_helix(koopman):
    lifting, design = koopman
    ref = sample_references("helix", 2, np.random.default_rng(99), duration=20.0, dt=DT, params=PARAMS)
    x0 = perturb(ref.x[:, 0], sample_offsets(np.random.default_rng(3), 2, 0.5, 0.0, np.radians(10), 0.5))
    x, _ = simulate(PARAMS, KoopmanLQR(PARAMS, lifting, design.lifted_gain), ref, DT, x0=x0)
    pos_err = np.linalg.norm(x[:, :, 0:3] - ref.x[:, :, 0:3], axis=-1)
    assert pos_err[:, 500:].max() < 0.05      # after a 5 s transient
    assert pos_err.max() < 1.0                 # bounded throughout


def test_controllers_clip_commands_to_motor_limits(koopman):
    lifting, design = koopman
    rng = np.random.default_rng(4)
    wild = perturb(hover_state(), sample_offsets(rng, 50, 5.0, 5.0, np.pi, 20.0))
    sample = hover_reference(50, 1).sample(0)
    for ctrl in (KoopmanLQR(PARAMS, lifting, design.lifted_gain), LocalLQR(PARAMS, DT, Q_PHYS, R_IN)):
        u = ctrl(wild, sample)
        assert u.min() >= PARAMS.motor_thrust_min and u.max() <= PARAMS.thrust_max
        assert (u == PARAMS.thrust_max).any() or (u == PARAMS.motor_thrust_min).any()


def test_hover_closed_loop_modes_are_those_of_the_local_lqr_through_an_identity_lifting():
    """Through Xi(x) = x, a gain K pinv(J) acts on the true vehicle exactly as the local LQR's K."""
    from pipeline.control_design import dlqr
    from pipeline.lqr_control import hover_closed_loop_modes, hover_linearization, lifting_jacobian_at_hover
    from pipeline.observables import Lifting

    params, dt = QuadrotorParams(), 0.01
    lifting = Lifting.from_config([{"name": "x"}])
    A, B = hover_linearization(params, dt)
    lqr = dlqr(A, B, 1e3 * np.eye(12), np.eye(4))
    gain = lqr.K @ np.linalg.pinv(lifting_jacobian_at_hover(lifting))
    rows = hover_closed_loop_modes(params, dt, lifting, gain, n_slowest=12)
    expected = np.sort(np.abs(lqr.closed_loop_eigenvalues))[::-1]
    got = [r["magnitude"] for r in rows]
    # One row per conjugate pair: each listed magnitude is one of the LQR's, slowest first.
    assert got == sorted(got, reverse=True)
    assert all(np.min(np.abs(expected - g)) < 1e-7 for g in got)
    assert got[0] == pytest.approx(expected[0], abs=1e-7)
    # Equal weights on an angle and its rate put the slow pole at sqrt(q_angle / q_rate) = 1 rad/s.
    assert rows[0]["time_constant_s"] == pytest.approx(1.0, rel=1e-3)
    assert any("yaw" in r["acts_on"] for r in rows if r["time_constant_s"] == pytest.approx(1.0, rel=1e-3))
