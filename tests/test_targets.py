"""Target calculation on identified models: hover input from hover data, exact linear steady states,
disturbances, the bilinear Jacobians and the feedforward wrapper."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.bilinear import Bilinear
from pipeline.controllers import Excitation, GeometricPD
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.observables import Lifting
from pipeline.regression import fit
from pipeline.simulation import simulate
from pipeline.targets import ModelFeedforward, feedforward, hover_output, steady_state
from pipeline.trajectories import hover_reference

DT = 0.01


def _hover_model(params: QuadrotorParams, observables: list[dict]):
    """A model identified from dithered hover flights of ``params``'s vehicle (PD-held, random headings)."""
    rng = np.random.default_rng(3)
    n = 4
    ref = hover_reference(n, 600, DT, params, position=(0.5, -0.2, 1.0), yaw=rng.uniform(-np.pi, np.pi, n))
    x, u = simulate(params, GeometricPD(params), ref, DT, excitation=Excitation(0.05, 5), rng=rng)
    lifting = Lifting.from_config(observables)
    z = lifting.lift(x, x)
    res = fit(z[:, :-1].reshape(-1, lifting.dim), z[:, 1:].reshape(-1, lifting.dim), u.reshape(-1, 4), "ls")
    return res.A, res.B, lifting


@pytest.mark.parametrize("mass_scale", [1.0, 1.2])
def test_hover_target_is_the_hover_input_of_the_identified_vehicle(mass_scale: float):
    # The vehicle flown for the data may be heavier than the nominal one: the target is its own
    # hover thrust m g / 4, known to the test from physics and to the target calculation only from data.
    nominal = QuadrotorParams()
    params = QuadrotorParams(mass=nominal.mass * mass_scale)
    A, B, lifting = _hover_model(params, [{"name": "const"}, {"name": "x"}])
    C = np.zeros((13, lifting.dim))
    C[:, 1:14] = np.eye(13)
    C_y, y = hover_output(C, [1.0, 2.0, 1.5], 0.4, lifting.constant_column)
    target = steady_state(A, B, C_y, y, u_prior=np.full(4, nominal.hover_thrust))
    # Within 1 %: the linear model in the quaternion averages the thrust axis over the dithered
    # tilts (0.3-0.9 % low here); the 20 % of a 1.2x mass are resolved many times over.
    assert target.u == pytest.approx(np.full(4, params.hover_thrust), rel=1e-2)
    x_hover = hover_state((1.0, 2.0, 1.5), 0.4)
    u_ff = feedforward(A, B, lifting, np.repeat(x_hover[None, None], 3, axis=1), np.eye(lifting.dim),
                       np.full(4, nominal.hover_thrust))
    assert u_ff[0] == pytest.approx(np.full((3, 4), params.hover_thrust), rel=1e-2)


def test_steady_state_of_a_linear_system_solves_its_equations():
    rng = np.random.default_rng(0)
    p, m = 5, 2
    A = 0.5 * rng.normal(size=(p, p)) / np.sqrt(p)
    B = rng.normal(size=(p, m))
    C_y = rng.normal(size=(m, p))
    y = rng.normal(size=(3, m))
    B_d, d = rng.normal(size=(p, 1)), rng.normal(size=(3, 1))
    t = steady_state(A, B, C_y, y, B_d=B_d, d=d)
    # Square and non-singular: the unique solution, independently by a dense solve.
    M = np.block([[np.eye(p) - A, -B], [C_y, np.zeros((m, m))]])
    w = np.linalg.solve(M, np.concatenate([d @ B_d.T, y], axis=1).T).T
    np.testing.assert_allclose(t.z, w[:, :p], atol=1e-10)
    np.testing.assert_allclose(t.u, w[:, p:], atol=1e-10)
    assert np.all(t.residual < 1e-10)


def test_a_disturbance_shifts_the_input_by_what_cancels_it():
    # z+ = a z + b u + d (scalar integrator-like plant): at z_s = y, u_s = ((1 - a) y - d) / b.
    a, b = 0.9, 0.5
    for d in (0.0, 0.3, -1.0):
        t = steady_state([[a]], [[b]], [[1.0]], [2.0], B_d=[[1.0]], d=[d])
        assert t.u[0] == pytest.approx(((1 - a) * 2.0 - d) / b, abs=1e-12)


def test_underdetermined_target_is_the_one_nearest_the_prior():
    # Two inputs with the same effect: every u1 + u2 = const holds the output; the prior decides.
    A, B, C = np.array([[0.5]]), np.array([[1.0, 1.0]]), np.array([[1.0]])
    t = steady_state(A, B, C, [1.0], u_prior=[1.0, 0.0])
    assert t.u.sum() == pytest.approx(0.5, abs=1e-12)
    assert t.u == pytest.approx([0.75, -0.25], abs=1e-12)


def test_bilinear_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    terms = Bilinear.from_names(lifting, ["x[6]", "x[7]"] if "x[6]" in lifting.names else list(lifting.names[7:9]),
                                np.full(4, 0.44), input_quadratic=True)
    _, terms = terms.fitted(rng.normal(size=(lifting.dim, 4 + terms.n_columns)))
    z, u = rng.normal(size=(2, lifting.dim)), rng.normal(size=(2, 4))
    h = 1e-6
    jac_u, jac_z = terms.input_jacobian(z, u), terms.state_jacobian(z, u)
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        np.testing.assert_allclose(jac_u[:, :, j], (terms.term(z, u + e) - terms.term(z, u - e)) / (2 * h), atol=1e-7)
    for j in range(lifting.dim):
        e = np.zeros(lifting.dim)
        e[j] = h
        np.testing.assert_allclose(jac_z[:, :, j], (terms.term(z + e, u) - terms.term(z - e, u)) / (2 * h), atol=1e-7)


def test_feedforward_recovers_the_inputs_of_a_model_trajectory():
    # A reference that IS a trajectory of the (bilinear) model: the feedforward is its inputs.
    rng = np.random.default_rng(2)
    lifting = Lifting.from_config([{"name": "x"}])
    p = lifting.dim
    A = np.eye(p) + 0.01 * rng.normal(size=(p, p))
    B = rng.normal(size=(p, 4))
    terms = Bilinear.from_names(lifting, list(lifting.names[:2]), np.zeros(4), input_quadratic=True)
    _, terms = terms.fitted(np.concatenate([B, 0.05 * rng.normal(size=(p, terms.n_columns))], axis=1))
    u_true = rng.normal(size=(6, 4)) * 0.1
    x = [hover_state()]
    for k in range(6):
        z = x[-1][None]
        x.append((z @ A.T + u_true[k] @ B.T + terms.term(z, u_true[k][None]))[0])
    u = feedforward(A, B, lifting, np.array(x)[None], np.eye(p), np.zeros(4), bilinear=terms)
    np.testing.assert_allclose(u[0, :6], u_true, atol=1e-9)
    np.testing.assert_allclose(u[0, 6], u_true[5], atol=1e-9)  # the last step repeats the one before


def test_feedforward_leaves_what_the_weight_cannot_see_at_the_start():
    # Only the sum of the four inputs moves coordinate 0: the sum is solved for, the split kept.
    lifting = Lifting.from_config([{"name": "x"}])
    p = lifting.dim
    B = np.zeros((p, 4))
    B[0] = 1.0
    x = np.repeat(hover_state()[None, None], 2, axis=1).copy()
    x[0, 1, 0] = 2.0
    u0 = np.array([1.0, 0.0, 0.0, -1.0])
    u = feedforward(np.eye(p), B, lifting, x, np.eye(p), u0)
    assert u[0, 0].sum() == pytest.approx(2.0, abs=1e-12)
    assert u[0, 0] - u0 == pytest.approx(np.full(4, 0.5), abs=1e-12)


def test_model_feedforward_replaces_the_reference_input():
    seen = []

    class Probe:
        def reset(self, n):
            pass

        def __call__(self, x, ref):
            seen.append(ref.u.copy())
            return ref.u

    params = QuadrotorParams()
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    # A model whose hover input is 2x the nominal one: gravity twice as strong in its eyes.
    A = np.eye(lifting.dim)
    B = np.zeros((lifting.dim, 4))
    B[6] = DT / (2 * params.mass)  # v_z
    A[6, 0] = -DT * params.gravity  # the constant pulls v_z down
    ctrl = ModelFeedforward(Probe(), A, B, lifting, np.eye(lifting.dim), np.full(4, params.hover_thrust))
    ref = hover_reference(1, 3, DT, params)
    x, _ = simulate(params, ctrl, ref, DT)
    assert np.allclose(np.array(seen), 2 * params.hover_thrust)
