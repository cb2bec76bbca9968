"""Bilinear input terms (pipeline.bilinear), the separate control model's lifting subset, and the
symmetry of the default predictor (heading frame, R and (q, omega) monomials, R kron u)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import regression
from pipeline.bilinear import Bilinear, hover_state, hover_thrusts
from pipeline.errors import ConfigError, DataError
from pipeline.observables import Lifting, paper_observables
from pipeline.prediction import predict, predict_windows
from tests.test_envelope import flights, rotate_translate  # noqa: F401 (fixture)

R9 = [f"R[{i},{j}]" for j in range(3) for i in range(3)]
POLY = {"name": "poly", "coords": ["q_w", "q_x", "q_y", "q_z", "omega_x", "omega_y", "omega_z"], "degree": 2}


#: improved's identify.bilinear (conf/experiment/improved.yaml).
DEFAULT_TERMS = R9 + ["omega_x", "omega_y", "omega_z"] + [f"R_omega[{i},2]" for i in range(3)] + \
    [f"R_omega2[{i},2]" for i in range(3)]


def attitude_lifting() -> Lifting:
    """The default predictor's lifting (conf/lift/heading_attitude.yaml) and the paper's coordinates."""
    return Lifting.from_config(paper_observables() + [{"name": "R"}, POLY, {"name": "thrust_axis_rate"},
                                                      {"name": "thrust_axis_rate2"}], dedup=True, frame="heading")


def fit(z, z_next, u, terms, **kwargs):
    """The identify stage's fit: the products as extra input columns, then split."""
    result = regression.fit(z, z_next, terms.inputs(z, u), **kwargs)
    return (result, *terms.fitted(result.B))


def exactly_bilinear(rng, p=6, m=3, cols=(1, 4), input_quadratic=False):
    """A random system z+ = A z + B u + N [(z_S - z*) kron (u - u*), quad(u - u*)] and data from it."""
    terms = Bilinear(tuple(f"z{c}" for c in cols), np.array(cols), rng.normal(size=len(cols)),
                     rng.normal(size=m), input_quadratic=input_quadratic)
    A = 0.9 * np.linalg.qr(rng.normal(size=(p, p)))[0]
    B, N = rng.normal(size=(p, m)), 0.3 * rng.normal(size=(p, terms.n_columns))
    z, u = rng.normal(size=(400, p)), rng.normal(size=(400, m))
    z_next = z @ A.T + u @ B.T + terms.products(z, u) @ N.T
    return A, B, N, terms, z, u, z_next


@pytest.mark.parametrize("input_quadratic", [False, True])
def test_an_exactly_bilinear_system_is_recovered_exactly(input_quadratic):
    A, B, N, terms, z, u, z_next = exactly_bilinear(np.random.default_rng(1), input_quadratic=input_quadratic)
    result, B_fit, fitted = fit(z, z_next, u, terms, method="ls")
    np.testing.assert_allclose(result.A, A, atol=1e-10)
    np.testing.assert_allclose(B_fit, B, atol=1e-10)
    np.testing.assert_allclose(fitted.N, N, atol=1e-10)
    # And the rollout with the products of the *predicted* z is the system's own.
    z0, us = z[:5], np.random.default_rng(2).normal(size=(5, 20, u.shape[1]))
    truth, zk = [], z0
    for k in range(20):
        zk = zk @ A.T + us[:, k] @ B.T + terms.products(zk, us[:, k]) @ N.T
        truth.append(zk)
    np.testing.assert_allclose(predict(result.A, B_fit, np.eye(z.shape[1]), z0, us, fitted),
                               np.stack(truth, axis=1), atol=1e-9)


def test_l1_with_the_bilinear_and_quadratic_columns_recovers_a_sparse_system():
    """identify=l1 on the extended inputs [u, products]: the support of a sparse exactly bilinear
    system with thrust-product terms is recovered, N included, and FISTA converges."""
    rng = np.random.default_rng(8)
    p, m = 5, 2
    # Small offsets keep the product columns nearly uncorrelated with z and u (the lasso recovers a
    # support only when the true columns are not well represented by the others).
    terms = Bilinear(("z1", "z3"), np.array([1, 3]), 0.1 * rng.normal(size=2), 0.1 * rng.normal(size=m),
                     input_quadratic=True)
    q = p + m + terms.n_columns  # 5 + 2 + 4 + 3
    theta = rng.uniform(0.5, 1.5, (p, q)) * rng.choice([-1.0, 1.0], (p, q))
    theta[rng.random((p, q)) < 0.7] = 0.0
    theta[:, p + m:][:, [0, -1]] = [[1.0, -0.8]] * p  # a product and a thrust square in every row
    z, u = rng.normal(size=(3000, p)), rng.normal(size=(3000, m))
    regressors = np.concatenate([z, terms.inputs(z, u)], axis=1)
    z_next = regressors @ theta.T + 0.01 * rng.normal(size=(3000, p))
    result, B, fitted = fit(z, z_next, u, terms, method="l1", alpha=0.02)
    estimate = np.concatenate([result.A, B, fitted.N], axis=1)
    np.testing.assert_array_equal(estimate != 0, theta != 0)
    np.testing.assert_allclose(estimate, theta, atol=0.1)  # lasso shrinks by ~alpha in scaled units
    assert result.info["l1"]["converged"]


def test_a_linear_model_cannot_fit_it_and_a_plain_fit_is_the_linear_one():
    A, B, N, terms, z, u, z_next = exactly_bilinear(np.random.default_rng(3))
    linear, B_lin, none = fit(z, z_next, u, Bilinear.none(u.shape[1]), method="ls")
    assert none.size == 0 and none.N.shape == (z.shape[1], 0)
    assert np.max(np.abs(z_next - z @ linear.A.T - u @ B_lin.T)) > 0.1


@pytest.mark.parametrize("input_quadratic", [False, True])
def test_products_vanish_at_hover_so_A_B_are_the_hover_linearisation(input_quadratic):
    """d z+/d z and d z+/d u at (z*, u*) are A and B: the controllers' model."""
    A, B, N, terms, *_ = exactly_bilinear(np.random.default_rng(4), input_quadratic=input_quadratic)
    terms = Bilinear(terms.names, terms.columns, terms.z_offset, terms.u_offset, N, input_quadratic)
    z_star = np.zeros(A.shape[0])
    z_star[terms.columns] = terms.z_offset
    step = lambda z, u: z @ A.T + u @ B.T + terms.term(z, u)  # noqa: E731
    eps = 1e-6
    jac_z = np.stack([(step(z_star + eps * e, terms.u_offset) - step(z_star - eps * e, terms.u_offset)) / (2 * eps)
                      for e in np.eye(A.shape[0])], axis=1)
    jac_u = np.stack([(step(z_star, terms.u_offset + eps * e) - step(z_star, terms.u_offset - eps * e)) / (2 * eps)
                      for e in np.eye(B.shape[1])], axis=1)
    np.testing.assert_allclose(jac_z, A, atol=1e-8)
    np.testing.assert_allclose(jac_u, B, atol=1e-8)


def test_terms_are_taken_about_the_level_state_and_hover_thrust():
    lifting = attitude_lifting()
    terms = Bilinear.from_names(lifting, R9, hover_thrusts({"mass": 0.18, "gravity": 9.81}))
    np.testing.assert_allclose(terms.z_offset, np.eye(3).reshape(-1, order="F"))  # R = I, vec by columns
    np.testing.assert_allclose(terms.u_offset, 0.18 * 9.81 / 4)
    np.testing.assert_allclose(terms.products(lifting.lift(hover_state(), hover_state()), terms.u_offset), 0.0)


def test_input_quadratic_products_are_the_upper_triangle_of_the_outer_product():
    terms = Bilinear(("a",), np.array([0]), np.array([0.5]), np.array([1.0, 2.0, 3.0]), input_quadratic=True)
    z, u = np.array([[2.0, 9.0]]), np.array([[2.0, 4.0, 7.0]])
    du = u[0] - terms.u_offset  # [1, 2, 4]
    expected = np.concatenate([1.5 * du, [1, 2, 4, 4, 8, 16]])
    np.testing.assert_allclose(terms.products(z, u)[0], expected)
    assert terms.n_columns == 9
    with pytest.raises(ConfigError, match="input_quadratic"):
        Bilinear.from_names(attitude_lifting(), R9, np.ones(4), input_quadratic="yes")


def test_thrust_products_are_what_the_rigid_body_one_step_map_lacks():
    """The RK4 step of the body rates under thrusts held over it has a term quadratic in the
    thrusts, -(dt^3 / 3) J^-1 (alpha x J alpha) with alpha = J^-1 tau(u): with quad(u - u*) the
    default predictor's regressors fit the simulator's rate update ~10x closer than without, on
    random states and dithered thrusts (a second, independent model: pipeline.dynamics)."""
    from pipeline.dynamics import QuadrotorParams, rk4_step

    rng = np.random.default_rng(7)
    params, dt, n = QuadrotorParams(), 0.01, 4000
    x = np.zeros((n, 13))
    q = np.concatenate([np.ones((n, 1)), 0.2 * rng.normal(size=(n, 3))], axis=1)
    x[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    x[:, 3:6], x[:, 10:13] = rng.normal(size=(n, 3)), 0.3 * rng.normal(size=(n, 3))  # rad/s, as flown
    u_star = hover_thrusts({"mass": params.mass, "gravity": params.gravity})
    u = u_star + rng.uniform(-0.1, 0.1, size=(n, 4))
    rates = rk4_step(x, u, params, dt)[:, 10:13]
    lifting = attitude_lifting()
    z = lifting.lift(x, x)
    residual = {}
    for quadratic in (False, True):
        terms = Bilinear.from_names(lifting, DEFAULT_TERMS, u_star, input_quadratic=quadratic)
        regressors = np.concatenate([z, terms.inputs(z, u)], axis=1)
        coef = np.linalg.lstsq(regressors, rates, rcond=None)[0]
        residual[quadratic] = np.sqrt(np.mean((regressors @ coef - rates) ** 2))
    assert residual[True] < residual[False] / 10, residual


@pytest.mark.parametrize("names, match", [(["R[0,0]", "R[0,0]"], "repeats"), (["nope"], "not a coordinate"),
                                          ("R[0,0]", "must be a list")])
def test_bad_bilinear_names_are_config_errors(names, match):
    with pytest.raises(ConfigError, match=match):
        Bilinear.from_names(attitude_lifting(), names, np.ones(4))


def test_hover_thrusts_need_mass_and_gravity():
    with pytest.raises(DataError, match="mass"):
        hover_thrusts({"dt": 0.01}, "trajectories.npz")
    with pytest.raises(DataError, match="> 0"):
        hover_thrusts({"mass": 0.0, "gravity": 9.81})


def test_stored_terms_with_wrong_shapes_are_refused():
    with pytest.raises(DataError, match="do not fit together"):
        Bilinear.from_arrays(["a"], [0], [1.0], np.ones(4), np.zeros((5, 3)), p=5)
    with pytest.raises(DataError, match="do not fit together"):
        Bilinear.from_arrays(["a"], [7], [1.0], np.ones(4), np.zeros((5, 4)), p=5)


def test_control_subset_selects_the_same_functions():
    big = attitude_lifting()
    small, cols = big.subset(paper_observables())
    assert small.dim == 29 and small.frame == "heading"
    x = np.random.default_rng(5).normal(size=(7, 13))
    np.testing.assert_allclose(big.lift(x, x[::-1])[:, cols], small.lift(x, x[::-1]), atol=0)
    with pytest.raises(ConfigError, match="not a coordinate"):
        small.subset([{"name": "x"}, {"name": "R"}])
    with pytest.raises(ConfigError, match="rbf"):
        big.subset([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_centres": 2}])


@pytest.mark.parametrize("angle", [0.7, -2.9, np.pi])
def test_default_predictor_is_symmetric_under_rotation_and_translation(flights, angle):  # noqa: F811
    """The default prediction (bilinear, re-lifted every step): a flight and the same flight
    turned about z and moved give the same prediction, turned and moved, to 1e-10."""
    _, x, u = flights
    lifting = attitude_lifting()
    rng = np.random.default_rng(0)
    p = lifting.dim
    terms = Bilinear.from_names(lifting, DEFAULT_TERMS, np.full(4, 0.44), input_quadratic=True)
    A = np.eye(p) + 0.01 * rng.normal(size=(p, p)) / np.sqrt(p)
    B = 0.01 * rng.normal(size=(p, 4))
    terms = Bilinear(terms.names, terms.columns, terms.z_offset, terms.u_offset,
                     0.01 * rng.normal(size=(p, terms.n_columns)), True)
    traj, start = np.array([0, 1, 2, 1]), np.array([0, 50, 120, 300])
    shift = [3.0, -7.0, 2.5]
    y = rotate_translate(x, angle, shift)
    y[..., 6:10] *= -1.0  # the other sign of every quaternion: the same attitude
    pred_x, _ = predict_windows(A, B, lifting.C, lifting, x, u, traj, start, 150, 1, terms)
    pred_y, _ = predict_windows(A, B, lifting.C, lifting, y, u, traj, start, 150, 1, terms)
    expected = rotate_translate(pred_x, angle, shift)
    assert np.all(np.isfinite(pred_x)) and np.max(np.abs(pred_x - x[traj[:, None], start[:, None] + 1 +
                                                              np.arange(150)])) > 1e-3  # not trivial
    np.testing.assert_allclose(pred_y[..., 0:6], expected[..., 0:6], atol=1e-10)
    np.testing.assert_allclose(np.abs(np.sum(pred_y[..., 6:10] * expected[..., 6:10], axis=-1)),
                               np.sum(expected[..., 6:10] ** 2, axis=-1), atol=1e-10)
    np.testing.assert_allclose(pred_y[..., 10:13], expected[..., 10:13], atol=1e-10)


def test_poly_products_equal_the_powers_they_name():
    """The gathered-product evaluation of ``poly`` against the exponent table, degrees 2..4."""
    lifting = Lifting.from_config([{"name": "x"}, {"name": "poly", "coords": ["p_x", "q_y", "omega_z"],
                                                   "degree": 4}])
    x = np.random.default_rng(6).normal(size=(5, 3, 13))
    family = lifting._families[1]
    xs = x[..., list(family.coords)]
    np.testing.assert_allclose(family.evaluate(x), np.prod(xs[..., None, :] ** family.exponents, axis=-1),
                               rtol=1e-14)
    assert family.evaluate(x).shape == (5, 3, 31)  # 6 + 10 + 15 monomials of degree 2, 3, 4


def test_a_prediction_that_blows_up_scores_inf_and_does_not_stop_the_evaluation():
    from pipeline.controllers import CascadedPID
    from pipeline.dynamics import QuadrotorParams
    from pipeline.evaluation import EvaluationSettings, Flights, Offsets, evaluate
    from pipeline.simulation import simulate
    from pipeline.trajectories import sample_references

    params, dt = QuadrotorParams(), 0.01
    ref = sample_references("helix", 2, np.random.default_rng(0), duration=4.0, dt=dt, yaw_mode="zero")
    x, u = simulate(params, CascadedPID(params, dt), ref, dt)
    flights = Flights(ref.t, x, u, ref, ["a", "b"], ["helix", "helix"], ["zero", "zero"])
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}], frame="heading")
    A = 50.0 * np.eye(lifting.dim)  # grows 50x a step: overflows to inf, then nan, within a window
    settings = EvaluationSettings(
        horizons=(300,), windows_per_flight=2, max_horizon=300, closed_loop_duration=0.5,
        closed_loop_offset=Offsets(0.1, 0.0, 0.05, 0.1), hover_trials=1, hover_duration=0.5,
        hover_offset=Offsets(0.1, 0.0, 0.05, 0.1), hover_random_heading=False, success_position=10.0,
        success_attitude=1.0, n_bootstrap=50, confidence=0.95, small_signal={})
    with np.errstate(all="ignore"):
        result = evaluate(A, np.zeros((lifting.dim, 4)), lifting.C, lifting, flights, params, dt, settings,
                          {}, seed=0)
    assert not np.all(np.isfinite(result.predictions[300][0]))
    for row in result.nrmse_rows:
        assert row["mean"] == np.inf and row["ci_low"] == np.inf and row["ci_high"] == np.inf, row
