"""Vehicle model: analytic motions, sign conventions, a second formulation and a second solver."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline.dynamics import (
    VEHICLE_BLOCK,
    QuadrotorParams,
    cross,
    hover_state,
    mixer_matrix,
    rk4_step,
    state_derivative,
    thrusts_to_wrench,
    vehicle_blocks,
    wrench_to_thrusts,
)
from pipeline.errors import ConfigError
from pipeline.rotation import quat_multiply, quat_to_euler, quat_to_rotmat
from pipeline.simulation import rollout

P = QuadrotorParams()
DT = 0.01


def random_states(rng: np.random.Generator, k: int) -> np.ndarray:
    x = rng.normal(size=(k, 13))
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    return x


def reference_derivative(x: np.ndarray, u: np.ndarray, p: QuadrotorParams) -> np.ndarray:
    """The paper's vector field written directly with rotation matrices and quaternion products."""
    q, w = x[:, 6:10], x[:, 10:13]
    jdiag = np.array(p.inertia)
    f_total = u.sum(axis=1)
    l, c = p.arm_length, p.c_tau
    tau = np.stack(
        [
            l * (-u[:, 0] - u[:, 1] + u[:, 2] + u[:, 3]),
            l * (-u[:, 0] + u[:, 1] + u[:, 2] - u[:, 3]),
            c * (-u[:, 0] + u[:, 1] - u[:, 2] + u[:, 3]),
        ],
        axis=1,
    )
    out = np.empty_like(x)
    out[:, 0:3] = x[:, 3:6]
    out[:, 3:6] = np.einsum("kij,kj->ki", quat_to_rotmat(q), np.c_[0 * f_total, 0 * f_total, f_total]) / p.mass
    out[:, 5] -= p.gravity
    out[:, 6:10] = 0.5 * quat_multiply(q, np.c_[np.zeros(len(x)), w])
    out[:, 10:13] = (tau - np.cross(w, jdiag * w)) / jdiag
    return out


def test_vector_field_matches_direct_formulation() -> None:
    rng = np.random.default_rng(0)
    x = random_states(rng, 50)
    u = rng.uniform(0.0, P.thrust_max, size=(50, 4))
    want = reference_derivative(x, u, P)
    np.testing.assert_allclose(state_derivative(x, u, P), want, rtol=1e-12, atol=1e-10)


def test_cross_matches_numpy() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 7, 5, 3))
    np.testing.assert_allclose(cross(a, b), np.cross(a, b), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("yaw", [0.0, 1.1, -2.5])
def test_hover_equilibrium_holds_for_30_s(yaw: float) -> None:
    x0 = hover_state((1.0, -2.0, 3.0), yaw)
    u = np.full((1, 3000, 4), P.hover_thrust)
    xs = rollout(P, x0[None], u, DT)
    assert np.max(np.abs(xs[0] - x0)) < 1e-12


def test_free_fall_matches_g_t2_over_2() -> None:
    rng = np.random.default_rng(2)
    x0 = random_states(rng, 4)
    x0[:, 3:6] = rng.normal(size=(4, 3))
    x0[:, 10:13] = 0.0
    steps = 200
    xs = rollout(P, x0, np.zeros((4, steps, 4)), DT)
    t = np.arange(steps + 1) * DT
    want = x0[:, None, 0:3] + x0[:, None, 3:6] * t[:, None]
    want[..., 2] -= 0.5 * P.gravity * t**2
    np.testing.assert_allclose(xs[..., 0:3], want, atol=1e-10)
    np.testing.assert_allclose(xs[..., 6:10], np.broadcast_to(x0[:, None, 6:10], xs[..., 6:10].shape), atol=1e-14)


def test_pure_yaw_torque_spins_up_linearly() -> None:
    tau_z = 2e-4  # N m
    u = wrench_to_thrusts([P.mass * P.gravity, 0.0, 0.0, tau_z], P)
    steps = 100
    xs = rollout(P, hover_state()[None], np.broadcast_to(u, (1, steps, 4)), DT)[0]
    t = np.arange(steps + 1) * DT
    alpha = tau_z / P.inertia[2]
    np.testing.assert_allclose(xs[:, 12], alpha * t, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(xs[:, 10:12], 0.0, atol=1e-15)
    np.testing.assert_allclose(quat_to_euler(xs[:, 6:10])[:, 2], 0.5 * alpha * t**2, atol=1e-9)
    np.testing.assert_allclose(xs[:, 0:6], 0.0, atol=1e-12)


def test_mixer_is_the_papers_formula() -> None:
    rng = np.random.default_rng(3)
    t0, t1, t2, t3 = rng.uniform(0, 1, size=4)
    l, c = P.arm_length, P.c_tau
    want = [t0 + t1 + t2 + t3, l * (-t0 - t1 + t2 + t3), l * (-t0 + t1 + t2 - t3), c * (-t0 + t1 - t2 + t3)]
    np.testing.assert_allclose(mixer_matrix(P) @ [t0, t1, t2, t3], want, rtol=1e-14)


@pytest.mark.parametrize(
    ("raised", "axis", "accel_axis", "accel_sign"),
    [
        ((2, 3), 0, 1, -1.0),  # +tau_x -> positive roll -> thrust tilts towards -y
        ((1, 2), 1, 0, +1.0),  # +tau_y -> positive pitch -> thrust tilts towards +x
        ((1, 3), 2, None, 0.0),  # +tau_z -> positive yaw rate, no tilt
    ],
)
def test_torque_signs_follow_the_mixing(raised, axis, accel_axis, accel_sign) -> None:
    u = np.full(4, P.hover_thrust)
    u[list(raised)] += 0.01
    wrench = thrusts_to_wrench(u, P)
    assert wrench[1 + axis] > 0 and np.all(np.abs(np.delete(wrench[1:], axis)) < 1e-15)
    xs = rollout(P, hover_state()[None], np.broadcast_to(u, (1, 20, 4)), DT)[0]
    assert xs[-1, 10 + axis] > 0
    assert quat_to_euler(xs[-1, 6:10])[axis] > 0
    if accel_axis is not None:
        assert np.sign(xs[-1, 3 + accel_axis]) == accel_sign


def test_mixer_round_trip() -> None:
    rng = np.random.default_rng(4)
    thrusts = rng.uniform(0, 1, size=(10, 4))
    wrench = rng.normal(size=(3, 10, 4))
    np.testing.assert_allclose(wrench_to_thrusts(thrusts_to_wrench(thrusts, P), P), thrusts, rtol=1e-12)
    np.testing.assert_allclose(thrusts_to_wrench(wrench_to_thrusts(wrench, P), P), wrench, rtol=1e-12, atol=1e-15)


def test_quaternion_norm_stays_one_while_tumbling() -> None:
    rng = np.random.default_rng(5)
    x0 = random_states(rng, 8)
    x0[:, 10:13] *= 20.0
    u = rng.uniform(0, P.thrust_max, size=(8, 1000, 4))
    xs = rollout(P, x0, u, DT)
    np.testing.assert_allclose(np.linalg.norm(xs[..., 6:10], axis=-1), 1.0, atol=1e-14)


def test_torque_free_body_conserves_angular_momentum_and_energy() -> None:
    # Zero torque: Euler's equations of an asymmetric body; world angular momentum R J w and
    # rotational energy are invariants (a truth independent of the integrator).
    u = wrench_to_thrusts([0.0, 0.0, 0.0, 0.0], P)
    x0 = hover_state()
    x0[10:13] = [3.0, 0.2, 1.0]
    xs = rollout(P, x0[None], np.broadcast_to(u, (1, 500, 4)), 0.002)[0]
    jdiag = np.array(P.inertia)
    momentum = np.einsum("kij,kj->ki", quat_to_rotmat(xs[:, 6:10]), jdiag * xs[:, 10:13])
    energy = 0.5 * np.sum(jdiag * xs[:, 10:13] ** 2, axis=1)
    np.testing.assert_allclose(momentum, np.broadcast_to(momentum[0], momentum.shape), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(energy, energy[0], rtol=1e-8)
    assert np.ptp(xs[:, 10]) > 0.1  # the rates really evolve (intermediate-axis coupling)


def test_rk4_is_fourth_order_against_a_second_solver() -> None:
    rng = np.random.default_rng(6)
    x0 = random_states(rng, 1)[0]
    x0[10:13] = [4.0, -3.0, 2.0]
    u = np.array([0.3, 0.5, 0.4, 0.6])
    horizon = 1.0

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        return reference_derivative(y[None], u[None], P)[0]

    truth = solve_ivp(rhs, (0.0, horizon), x0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    errors = []
    for dt in (0.04, 0.02, 0.01):
        x = x0[None]
        for _ in range(round(horizon / dt)):
            x = rk4_step(x, u[None], P, dt)
        errors.append(np.max(np.abs(x[0] - truth)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 12) & (ratios < 20)), (errors, ratios)


def test_rk4_batches_vehicles_independently() -> None:
    rng = np.random.default_rng(7)
    x = random_states(rng, 6)
    u = rng.uniform(0, P.thrust_max, size=(6, 4))
    batched = rk4_step(x, u, P, DT)
    single = np.concatenate([rk4_step(x[i:i + 1], u[i:i + 1], P, DT) for i in range(6)])
    # BLAS picks different kernels for one and for several vehicles: equal up to rounding.
    np.testing.assert_allclose(batched, single, rtol=1e-13, atol=1e-15)


def test_rk4_blocks_of_a_large_batch_match_single_vehicles() -> None:
    rng = np.random.default_rng(8)
    k = VEHICLE_BLOCK + 5
    x = random_states(rng, k)
    u = rng.uniform(0, P.thrust_max, size=(k, 4))
    batched = rk4_step(x, u, P, DT)
    for i in (0, VEHICLE_BLOCK - 1, VEHICLE_BLOCK, k - 1):
        np.testing.assert_allclose(batched[i], rk4_step(x[i:i + 1], u[i:i + 1], P, DT)[0], rtol=1e-13, atol=1e-15)
    assert [b.stop - b.start for b in vehicle_blocks(k)] == [VEHICLE_BLOCK, 5]


def test_hover_state_layout() -> None:
    x = hover_state((1.0, 2.0, 3.0), 0.7)
    np.testing.assert_allclose(x[0:3], [1, 2, 3])
    np.testing.assert_allclose(quat_to_euler(x[6:10]), [0, 0, 0.7], atol=1e-15)
    assert np.all(x[3:6] == 0) and np.all(x[10:13] == 0)


def test_params_resolve_thrust_limit_and_serialise() -> None:
    p = QuadrotorParams(inertia=[2.5e-4, 2.32e-4, 3.738e-4])  # configs hand over lists
    p.validate()
    d = p.to_dict()
    assert d["motor_thrust_max"] == pytest.approx(2 * p.hover_thrust)
    assert d["inertia"] == [2.5e-4, 2.32e-4, 3.738e-4]
    assert hash(p) == hash(QuadrotorParams())


@pytest.mark.parametrize(
    ("kwargs", "key", "text"),
    [
        ({"mass": -1.0}, "mass", "must be > 0"),
        ({"inertia": (2.5e-4, 0.0, 3.7e-4)}, "inertia", "positive definite"),
        ({"inertia": (2.5e-4, 2.3e-4)}, "inertia", "positive definite"),
        ({"inertia": "heavy"}, "inertia", "3 numbers"),
        ({"arm_length": 0.0}, "arm_length", "must be > 0"),
        ({"c_tau": -0.01}, "c_tau", "must be > 0"),
        ({"gravity": float("nan")}, "gravity", "must be finite"),
        ({"motor_thrust_min": -0.1}, "motor_thrust_min", ">= 0"),
        ({"motor_thrust_min": 0.5}, "motor_thrust_min", "above hover thrust"),
        ({"motor_thrust_max": 0.3}, "motor_thrust_max", "below hover thrust"),
        ({"motor_thrust_min": 0.2, "motor_thrust_max": 0.1}, "motor_thrust_max", "> motor_thrust_min"),
    ],
)
def test_params_validation(kwargs, key, text) -> None:
    with pytest.raises(ConfigError) as info:
        QuadrotorParams(**kwargs).validate()
    assert info.value.key == key
    assert text in info.value.message
    assert "\n" not in str(info.value)
