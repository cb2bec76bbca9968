"""Estimators and offset-free control: the filter gain against the DARE and control.dlqe, noise
covariances against known ones, a constant disturbance rejected with zero steady-state error,
and config errors."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from pipeline.control_design import design_lqr
from pipeline.controller_registry import ControllerContext, controller_builders
from pipeline.dynamics import QuadrotorParams, hover_state, rk4_step
from pipeline.errors import ConfigError, ModelError
from pipeline.estimation import (DisturbanceKalman, Estimated, EstimatorContext, KalmanSettings,
                                 check_detectable, check_estimators, kalman_gain, model_step,
                                 residual_covariances, with_estimators)
from pipeline.lqr_control import (DisturbanceTarget, KoopmanLQR, disturbance_matrix, lifting_jacobian_at_hover,
                                  linearize_at_hover, perturb, rotate_disturbance, state_error)
from pipeline.mpc import KoopmanMPC, MpcSettings
from pipeline.observables import Lifting, _heading_twist, _yaw_rotation
from pipeline.state import STATE_DIM
from pipeline.trajectories import ReferenceSample, hover_reference

DT = 0.01
PARAMS = QuadrotorParams()
DESIGN_Q = np.diag([1e3, 1e3, 1e3, 5e2, 5e2, 5e2, 3e3, 3e3, 7e3, 1e2, 1e2, 4e2])


def linear_system():
    """The RK4 map's exact affine linearisation at hover, as a lifted model ``z = [1, x]``:
    a linear test system in the quadrotor's coordinates, with its LQR design."""
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}], frame="heading")
    x0, u0 = hover_state(), np.full(4, PARAMS.hover_thrust)
    h = 1e-6
    f = lambda x, u: rk4_step(x, u, PARAMS, DT)  # noqa: E731
    eye = np.eye(STATE_DIM) * h
    A = (f(x0 + eye, np.tile(u0, (13, 1))) - f(x0 - eye, np.tile(u0, (13, 1)))).T / (2 * h)
    eu = np.eye(4) * h
    B = (f(np.tile(x0, (4, 1)), u0 + eu) - f(np.tile(x0, (4, 1)), u0 - eu)).T / (2 * h)
    c = f(x0[None], u0[None])[0] - A @ x0 - B @ u0
    A_z = np.block([[np.ones((1, 1)), np.zeros((1, 13))], [c[:, None], A]])
    B_z = np.vstack([np.zeros((1, 4)), B])
    C = np.hstack([np.zeros((13, 1)), np.eye(13)])
    res = design_lqr(A_z, B_z, C, DESIGN_Q, np.eye(4), 0, uncontrollable="exclude")
    design = {"K": res.K, "K_lifted": res.lifted_gain, "T": res.T, "A_design": res.A_design,
              "B_design": res.B_design, "Q": res.Q, "R": res.R, "P": res.P, "Q_physical": DESIGN_Q}
    model = {"A": A_z, "B": B_z, "C": C, "u_hover": u0}
    return ControllerContext(PARAMS, DT, lifting, model, design)


def test_kalman_gain_solves_the_filter_dare_and_equals_dlqe():
    rng = np.random.default_rng(3)
    n, m = 5, 3
    F = np.eye(n) + 0.2 * rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    W = np.diag(rng.uniform(0.1, 1.0, n))
    V = np.diag(rng.uniform(0.1, 1.0, m))
    L, P = kalman_gain(F, H, W, V)
    # The DARE itself, and python-control's estimator gain (a second solver).
    resid = F @ P @ F.T - F @ P @ H.T @ np.linalg.solve(H @ P @ H.T + V, H @ P @ F.T) + W - P
    assert np.max(np.abs(resid)) < 1e-9 * np.max(np.abs(P))
    L_ref, P_ref, _ = control.dlqe(F, np.eye(n), H, W, V)
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-10)
    # dlqe returns the one-step predictor gain F L (x_prior+ = F x_prior + F L (y - H x_prior)).
    np.testing.assert_allclose(F @ L, L_ref, rtol=1e-8, atol=1e-10)
    # The error of the filtered estimate is stable.
    assert np.max(np.abs(np.linalg.eigvals((np.eye(n) - L @ H) @ F))) < 1


def test_disturbance_filter_gain_is_the_dare_gain_of_its_augmented_model():
    ctx = linear_system()
    lifting, model = ctx.lifting, ctx.model
    step = model_step(lifting, model["A"], model["B"], model["C"])
    hover = np.repeat(hover_state()[None], 1, axis=0)
    F, _ = linearize_at_hover(lambda x, u: step(x, u, np.repeat(hover, len(x), 0)), model["u_hover"],
                              from_successor=True)
    W, V = np.diag(np.full(12, 1e-6)), np.diag(np.full(12, 1e-4))
    kf = DisturbanceKalman(step, DT, F, W, V, KalmanSettings(covariance="config"))
    E = disturbance_matrix(DT)
    F_aug = np.block([[F, E], [np.zeros((12, 12)), np.eye(12)]])
    H_aug = np.hstack([np.eye(12), np.zeros((12, 12))])
    walk = [0.7, 1.5, 0.01, 0.01]  # the default disturbance_std of each channel
    W_aug = scipy.linalg.block_diag(W, np.diag(np.repeat(np.square(walk) * DT, 3)))
    P = scipy.linalg.solve_discrete_are(F_aug.T, H_aug.T, W_aug, V)
    np.testing.assert_allclose(kf.L, P @ H_aug.T @ np.linalg.inv(H_aug @ P @ H_aug.T + V), rtol=1e-7, atol=1e-9)


def test_undetectable_disturbance_is_one_line_model_error():
    F = np.eye(2)
    F_aug = np.block([[F, np.zeros((2, 1))], [np.zeros((1, 2)), np.eye(1)]])  # d enters nowhere
    H = np.hstack([np.eye(2), np.zeros((2, 1))])
    with pytest.raises(ModelError, match="not detectable") as err:
        check_detectable(F_aug, H, np.eye(3))
    assert "\n" not in str(err.value)


def test_residual_covariances_recover_known_noise():
    """The linear test system under process noise, hovering on an LQR of its noisy measurement:
    the moment estimator returns the covariances the data were drawn with (2e5 steps)."""
    ctx = linear_system()
    step = model_step(ctx.lifting, ctx.model["A"], ctx.model["B"], ctx.model["C"], unit_quaternion=False)
    hover = hover_state()[None]
    F, _ = linearize_at_hover(lambda x, u: step(x, u, np.repeat(hover, len(x), 0)), ctx.model["u_hover"],
                              from_successor=True)
    rng = np.random.default_rng(0)
    K, N = 40, 5000
    # Process noise no smaller than a tenth of the measurement noise: W is what is left of the
    # lag-zero covariance after V, so a much smaller one drowns in its sampling error.
    w_std = np.array([1e-3] * 3 + [2e-3] * 3 + [2e-3] * 3 + [5e-3] * 3)
    v_std = np.array([3e-3] * 3 + [1e-2] * 3 + [4e-3] * 3 + [1e-2] * 3)
    law = KoopmanLQR(PARAMS, ctx.lifting, ctx.design["K_lifted"])
    ref = ReferenceSample(np.repeat(hover, K, 0), np.zeros((K, 3)), np.full((K, 4), PARAMS.hover_thrust))
    x = np.repeat(hover, K, 0)
    y = np.empty((K, N + 1, STATE_DIM))
    u = np.empty((K, N, 4))
    for k in range(N + 1):
        y[:, k] = perturb(x, rng.normal(size=(K, 12)) * v_std)
        if k < N:
            u[:, k] = law(y[:, k], ref)
            x = perturb(step(x, u[:, k], x), rng.normal(size=(K, 12)) * w_std)
    W, V = residual_covariances((y, u), step, F)
    np.testing.assert_allclose(np.sqrt(np.diag(V)), v_std, rtol=0.05)
    np.testing.assert_allclose(np.sqrt(np.diag(W)), w_std, rtol=0.2)


def _fly_linear(ctx: ControllerContext, kind: str, offset_free: bool, d: np.ndarray, steps: int,
                yaw: float = 0.4) -> np.ndarray:
    """Hover under a constant disturbance ``d`` (12,) on the linear test system (no quaternion
    normalisation, in the frame of the reference, the disturbance through the lifted ``J E``),
    the controller on a disturbance Kalman filter of that system; returns the states (steps + 1, 13)."""
    ref = hover_reference(1, steps, DT, PARAMS, position=(1.0, -2.0, 3.0), yaw=yaw)
    B_d = lifting_jacobian_at_hover(ctx.lifting) @ disturbance_matrix(DT)
    step = model_step(ctx.lifting, ctx.model["A"], ctx.model["B"], ctx.model["C"], unit_quaternion=False, B_d=B_d)
    hover = hover_state()[None]
    F, _ = linearize_at_hover(lambda x, u: step(x, u, np.repeat(hover, len(x), 0)), ctx.model["u_hover"],
                              from_successor=True)
    W, V = np.diag(np.full(12, 1e-6)), np.diag(np.full(12, 1e-4))
    des = ctx.design
    target = DisturbanceTarget(ctx.lifting, des["A_design"], des["B_design"], des["T"], ctx.model["C"], DT,
                               unit_quaternion=False) if offset_free else None
    if kind == "lqr":
        law = KoopmanLQR(PARAMS, ctx.lifting, des["K_lifted"], None if target is None else (target, des["K"]))
    else:
        law = KoopmanMPC(PARAMS, ctx.lifting, ctx.model["A"], ctx.model["B"], des["T"], des["A_design"],
                         des["B_design"], des["Q"], des["R"], des["P"], des["K"], MpcSettings(horizon=10), target)
    # Kinematic channels as fast as the physical ones, so that 30 s reach the steady state.
    settings = KalmanSettings(covariance="config", disturbance_std={"force": 0.5, "torque": 2.0, "position": 0.1,
                                                                    "attitude": 0.1})
    controller = Estimated(law, DisturbanceKalman(step, DT, F, W, V, settings))
    controller.reset(1)
    controller.preview(ref)
    x = np.empty((steps + 1, STATE_DIM))
    x[0] = perturb(ref.x[0, 0], np.r_[0.1, -0.1, 0.05, np.zeros(9)])[0]
    d_frame = rotate_disturbance(d[None], _yaw_rotation(_heading_twist(ref.x[:, 0])), to_world=False)
    for k in range(steps):
        u = controller(x[k:k + 1], ReferenceSample(ref.x[:, k], ref.acc[:, k], ref.u[:, k]))
        x[k + 1] = step(x[k:k + 1], u, ref.x[:, k], d_frame)[0]
    return x


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_constant_disturbance_is_rejected_with_zero_steady_state_error(kind):
    ctx = linear_system()
    # Every channel: accelerations (world, body) and kinematic model errors.
    d = np.array([0.8, -0.5, 0.6, 0.3, -0.2, 0.1, 0.01, 0.02, -0.01, 0.003, 0.0, -0.002])
    x = _fly_linear(ctx, kind, True, d, 3000)
    ref = hover_reference(1, 1, DT, PARAMS, position=(1.0, -2.0, 3.0), yaw=0.4).x[0, 0]
    err = state_error(x[-1:], ref[None])[0]
    assert np.max(np.abs(err[0:3])) < 1e-8, err[0:3]  # position
    assert abs(err[8]) < 1e-8  # yaw
    # Without the disturbance in the law the same flight keeps an offset: the test can fail.
    plain = _fly_linear(ctx, kind, False, d, 3000)
    assert np.max(np.abs(state_error(plain[-1:], ref[None])[0, 0:3])) > 1e-2


def test_estimator_config_errors_name_the_key():
    ctl = {"koopman_lqr": {"type": "koopman_lqr", "estimator": "kalman"}}
    cases = [
        ({"kalman": {"type": "kalman", "covariance": "guess"}}, "estimator.kalman.covariance"),
        ({"kalman": {"type": "kalman", "input_delay": -1}}, "estimator.kalman.input_delay"),
        ({"kalman": {"type": "kalman", "measurement_std": {"position": -1.0, "velocity": 1, "attitude": 1,
                                                           "angular_velocity": 1}}},
         "estimator.kalman.measurement_std.position"),
        ({"kalman": {"type": "kalman", "disturbance_std": {"wind": 1.0}}}, "estimator.kalman.disturbance_std.wind"),
        ({"kalman": {"type": "kalman", "gain": 3}}, "estimator.kalman"),
        ({"kalman": {"type": "magic"}}, "estimator.kalman.type"),
        ({"kalman": {"type": "none", "extra": 1}}, "estimator.kalman.extra"),
        ({"none": {"type": "none"}}, "controller.koopman_lqr.estimator"),
    ]
    for estimators, key in cases:
        with pytest.raises(ConfigError) as err:
            check_estimators(estimators, ctl)
        assert err.value.key == key, (estimators, err.value.key)
        assert "\n" not in str(err.value)


def test_residuals_without_records_is_a_config_error():
    ctx = linear_system()
    ctl = {"c": {"type": "koopman_lqr", "estimator": "kalman"}}
    with pytest.raises(ConfigError, match="estimator.kalman.covariance"):
        with_estimators(controller_builders(ctl, ctx), ctl, {"kalman": {"type": "kalman"}}, EstimatorContext(ctx))
