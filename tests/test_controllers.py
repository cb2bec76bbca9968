"""Controllers, excitation and the closed-loop simulator."""

from __future__ import annotations

import re

import numpy as np
import pytest

from pipeline.controllers import CascadedPID, Excitation, GeometricPD, clip_thrusts
from pipeline.dynamics import VEHICLE_BLOCK, QuadrotorParams, hover_state, rotmat_t
from pipeline.errors import ConfigError, SimulationDiverged
from pipeline.rotation import quat_to_euler, quat_to_rotmat
from pipeline.simulation import DivergenceLimits, _out_of_bounds, _reason, rollout, simulate
from pipeline.trajectories import (
    FlatOutputs,
    Reference,
    ReferenceSample,
    heading,
    reference_from_flat_outputs,
    sample_references,
    time_grid,
)

P = QuadrotorParams()
DT = 0.01
#: The default divergence criterion (conf/divergence/default.yaml).
LIMITS = DivergenceLimits(position_error=10.0, tilt=np.radians(90.0), angular_velocity=30.0)


def hover_reference(n: int, duration: float, position=(0.0, 0.0, 1.0)) -> Reference:
    t = time_grid(duration, DT)
    p = np.broadcast_to(np.asarray(position, dtype=float), (n, t.size, 3)).copy()
    zero = np.zeros_like(p)
    flat = FlatOutputs(p, zero, zero, zero, zero)
    return reference_from_flat_outputs(t, flat, *heading(flat, "zero"), P)


class Constant:
    """Open-loop thrusts per vehicle (K, 4); optionally NaN for one vehicle from a given step on."""

    def __init__(self, u: np.ndarray, nan_vehicle: int | None = None, nan_step: int = 0) -> None:
        self.u, self.nan_vehicle, self.nan_step = u, nan_vehicle, nan_step

    def reset(self, n_vehicles: int) -> None:
        self.k = 0

    def __call__(self, x: np.ndarray, ref: ReferenceSample) -> np.ndarray:
        u = self.u.copy()
        if self.nan_vehicle is not None and self.k >= self.nan_step:
            u[self.nan_vehicle] = np.nan
        self.k += 1
        return u


class FeedForward:
    def reset(self, n_vehicles: int) -> None:
        pass

    def __call__(self, x: np.ndarray, ref: ReferenceSample) -> np.ndarray:
        return ref.u


@pytest.fixture(scope="module")
def helices() -> Reference:
    return sample_references("helix", 3, np.random.default_rng(21), duration=30.0, dt=DT)


def position_error(x: np.ndarray, ref: Reference) -> np.ndarray:
    return np.linalg.norm(x[..., 0:3] - ref.x[..., 0:3], axis=-1)


# --------------------------------------------------------------------------------- GeometricPD

def test_component_major_rotation_matrices_match_rotation_module() -> None:
    q = np.random.default_rng(0).normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(rotmat_t(q.T).transpose(2, 0, 1), quat_to_rotmat(q), atol=1e-15)


def test_pd_batches_larger_than_a_block_match_single_vehicles() -> None:
    ref = sample_references("helix", VEHICLE_BLOCK + 3, np.random.default_rng(2), duration=0.05, dt=DT)
    x = ref.x[:, 0] + np.random.default_rng(3).normal(scale=0.05, size=(VEHICLE_BLOCK + 3, 13))
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    ctrl = GeometricPD(P)
    batched = ctrl(x, ref.sample(0))
    picks = [0, VEHICLE_BLOCK - 1, VEHICLE_BLOCK, VEHICLE_BLOCK + 2]
    single = np.concatenate([ctrl(x[i:i + 1], ReferenceSample(*(a[i:i + 1] for a in ref.sample(0)))) for i in picks])
    np.testing.assert_allclose(batched[picks], single, rtol=1e-12, atol=1e-15)


def test_pd_vertical_step_follows_the_sampled_data_double_integrator() -> None:
    # Level and on the z axis the PD reduces to m e'' = u, u_k = -k_p e_k - k_v e'_k held over each
    # step; that linear recursion is solved exactly here, independently of the simulator.
    wn, zeta = 2.0, 1.0
    ctrl = GeometricPD(P, position_omega_n=wn, position_zeta=zeta)
    ref = hover_reference(1, 4.0)
    x0 = hover_state((0.0, 0.0, 1.1))
    xs, us = simulate(P, ctrl, ref, DT, x0=x0[None])
    kp, kv = P.mass * wn**2, 2 * zeta * P.mass * wn
    e, de = 0.1, 0.0
    want = [e]
    for _ in range(ref.n_steps):
        acc = (-kp * e - kv * de) / P.mass
        e, de = e + de * DT + 0.5 * acc * DT**2, de + acc * DT
        want.append(e)
    np.testing.assert_allclose(xs[0, :, 2] - 1.0, want, atol=1e-12)
    np.testing.assert_allclose(xs[0, :, [0, 1, 7, 8, 9, 10, 11, 12]], 0.0, atol=1e-14)


def test_pd_yaw_offset_follows_the_sampled_data_attitude_loop() -> None:
    # Pure yaw about a principal axis: J psi'' = -K_R sin(psi) - K_w psi' with the torque held
    # over each step (the skew part of Rc^T R is sin(psi) about z).
    wn, zeta = 25.0, 0.9
    ctrl = GeometricPD(P, attitude_omega_n=wn, attitude_zeta=zeta)
    ref = hover_reference(1, 1.0)
    x0 = hover_state((0.0, 0.0, 1.0), yaw=0.02)
    xs, _ = simulate(P, ctrl, ref, DT, x0=x0[None])
    jz = P.inertia[2]
    psi, rate = 0.02, 0.0
    want = [psi]
    for _ in range(ref.n_steps):
        acc = (-jz * wn**2 * np.sin(psi) - 2 * zeta * jz * wn * rate) / jz
        psi, rate = psi + rate * DT + 0.5 * acc * DT**2, rate + acc * DT
        want.append(psi)
    np.testing.assert_allclose(quat_to_euler(xs[0, :, 6:10])[:, 2], want, atol=1e-9)
    np.testing.assert_allclose(xs[0, :, 0:6] - x0[0:6], 0.0, atol=1e-12)


def test_pd_tracks_helices_from_an_offset_start(helices) -> None:
    x0 = helices.x[:, 0].copy()
    x0[:, 0:3] += [0.3, -0.2, 0.25]
    x0[:, 3:6] += 0.2
    xs, us = simulate(P, GeometricPD(P), helices, DT, x0=x0)
    err = position_error(xs, helices)
    after = helices.t >= 5.0
    assert np.sqrt(np.mean(err[:, after] ** 2)) < 1e-3
    assert np.all(err[:, -1] < 1e-5)  # only the sample-and-hold of the command remains
    assert np.all((us >= P.motor_thrust_min) & (us <= P.thrust_max))


def test_pd_tracks_helices_with_dither(helices) -> None:
    exc = Excitation(amplitude=0.05, hold_steps=5)
    xs, us = simulate(P, GeometricPD(P), helices, DT, excitation=exc, rng=np.random.default_rng(0))
    err = position_error(xs, helices)
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert np.all((us >= P.motor_thrust_min) & (us <= P.thrust_max))
    assert np.std(us - helices.u[:, :-1]) > 0.01  # the dither really acts


def test_pd_tracks_tangent_yaw_helices() -> None:
    ref = sample_references("helix", 2, np.random.default_rng(4), duration=15.0, dt=DT, yaw_mode="tangent")
    x0 = ref.x[:, 0].copy()
    x0[:, 6:10] = [1.0, 0.0, 0.0, 0.0]  # start level with zero yaw, far from the reference heading
    xs, _ = simulate(P, GeometricPD(P), ref, DT, x0=x0)
    yaw_err = np.angle(np.exp(1j * (quat_to_euler(xs[..., 6:10])[..., 2] - quat_to_euler(ref.x[..., 6:10])[..., 2])))
    assert np.max(np.abs(yaw_err[:, ref.t >= 3.0])) < 1e-3
    assert np.max(position_error(xs, ref)[:, ref.t >= 8.0]) < 1e-3


def test_controllers_clip_to_motor_limits() -> None:
    ref = hover_reference(4, 0.1, position=(0.0, 0.0, 50.0))
    x = np.stack([hover_state((0.0, 0.0, z)) for z in (0.0, 100.0, 50.0, 49.0)])
    x[3, 10:13] = [30.0, -30.0, 10.0]
    for ctrl in (GeometricPD(P), CascadedPID(P, DT)):
        ctrl.reset(4)
        u = ctrl(x, ref.sample(0))
        assert np.all((u >= P.motor_thrust_min) & (u <= P.thrust_max))
        np.testing.assert_allclose(u[0], P.thrust_max)  # far below: full thrust
        np.testing.assert_allclose(u[1], P.motor_thrust_min)  # far above: motors off
    np.testing.assert_array_equal(clip_thrusts(np.array([-1.0, 0.2, 5.0, 0.0]), P), [0.0, 0.2, P.thrust_max, 0.0])


def test_pd_gains_report() -> None:
    g = GeometricPD(P, position_omega_n=3.0, attitude_omega_n=20.0).gains()
    assert g["k_p"] == pytest.approx(P.mass * 9.0)
    assert g["K_R"] == pytest.approx([j * 400.0 for j in P.inertia])
    assert g["type"] == "geometric_pd"


# --------------------------------------------------------------------------------- CascadedPID

def test_pid_tracks_helices_stably(helices) -> None:
    x0 = helices.x[:, 0].copy()
    x0[:, 0:3] += [0.3, -0.2, 0.25]
    xs, us = simulate(P, CascadedPID(P, DT), helices, DT, x0=x0)
    err = position_error(xs, helices)
    assert np.max(err) < 0.6
    assert np.sqrt(np.mean(err[:, helices.t >= 10.0] ** 2)) < 0.01
    assert np.all((us >= P.motor_thrust_min) & (us <= P.thrust_max))


def test_pid_tracks_tangent_yaw_through_the_wrap() -> None:
    ref = sample_references("helix", 2, np.random.default_rng(8), duration=20.0, dt=DT, yaw_mode="tangent")
    yaw_ref = quat_to_euler(ref.x[..., 6:10])[..., 2]
    assert np.any(np.abs(np.diff(yaw_ref, axis=1)) > np.pi)  # the reference heading wraps
    xs, _ = simulate(P, CascadedPID(P, DT), ref, DT)
    yaw_err = np.angle(np.exp(1j * (quat_to_euler(xs[..., 6:10])[..., 2] - yaw_ref)))
    assert np.max(np.abs(yaw_err)) < 0.01
    assert np.max(position_error(xs, ref)) < 0.01


def test_pid_integral_rejects_a_mass_error_and_anti_windup_clamps_it() -> None:
    # The plant is 5 % heavier than the controller believes. In steady state the z loop needs
    # m_c (kp e + ki I + g) = m_p g: with the integral free, e -> 0; clamped at |I| <= L, the
    # residual is e = (m_p g - m_c (g + ki L)) / (m_c kp).
    plant = QuadrotorParams(mass=P.mass * 1.05)
    ref = hover_reference(1, 25.0)  # slowest closed-loop pole -0.58 1/s: settled to ~1e-6
    gains = dict(position_kp=4.0, position_ki=2.0, position_kd=4.0)
    xs, _ = simulate(plant, CascadedPID(P, DT, **gains), ref, DT)
    assert abs(xs[0, -1, 2] - 1.0) < 1e-4
    limit = 0.05
    xs, _ = simulate(plant, CascadedPID(P, DT, position_integral_limit=limit, **gains), ref, DT)
    residual = (plant.mass * P.gravity - P.mass * (P.gravity + gains["position_ki"] * limit)) / (P.mass * gains["position_kp"])
    assert 1.0 - xs[0, -1, 2] == pytest.approx(residual, rel=1e-4)


def test_pid_needs_reset_for_the_batch_size() -> None:
    ctrl = CascadedPID(P, DT)
    ctrl.reset(2)
    ref = hover_reference(3, 0.1)
    with pytest.raises(ValueError, match="reset for 2 vehicles"):
        ctrl(ref.x[:, 0], ref.sample(0))


# ---------------------------------------------------------------------------------- Excitation

@pytest.mark.parametrize("distribution", ["uniform", "gaussian"])
def test_excitation_is_zero_mean_and_piecewise_constant(distribution) -> None:
    amp, hold = 0.05, 4
    d = Excitation(amplitude=amp, hold_steps=hold, distribution=distribution).sample(50, 1001, np.random.default_rng(1))
    assert d.shape == (50, 1001, 4)
    blocks = d[:, ::hold]  # one value per held block
    n = blocks.size
    std = amp / np.sqrt(3) if distribution == "uniform" else amp
    assert abs(blocks.mean()) < 4 * std / np.sqrt(n)
    assert blocks.std() == pytest.approx(std, rel=0.03)
    np.testing.assert_array_equal(np.repeat(blocks, hold, axis=1)[:, :1001], d)
    if distribution == "uniform":
        assert np.all(np.abs(d) <= amp)


def test_disabled_excitation_is_zero() -> None:
    assert not Excitation().enabled
    assert np.all(Excitation().sample(2, 10, np.random.default_rng(0)) == 0)


def test_excited_flight_respects_motor_limits() -> None:
    ref = hover_reference(2, 2.0)
    exc = Excitation(amplitude=1.0, hold_steps=1)  # larger than the whole thrust range
    xs, us = simulate(P, GeometricPD(P), ref, DT, excitation=exc, rng=np.random.default_rng(3))
    assert np.all((us >= P.motor_thrust_min) & (us <= P.thrust_max))
    assert np.any(us == P.thrust_max) and np.any(us == P.motor_thrust_min)
    assert np.all(np.isfinite(xs))
    with pytest.raises(ValueError, match="rng"):
        simulate(P, GeometricPD(P), ref, DT, excitation=exc)


# ---------------------------------------------------------------------------------- Simulator

def test_simulate_feeds_the_reference_of_each_step() -> None:
    t = time_grid(3.0, DT)
    tt = t[None, :, None]
    a = np.array([0.5, -0.3, 0.2])
    zero = np.zeros((1, t.size, 3))
    flat = FlatOutputs(0.5 * a * tt**2 + zero, a * tt + zero, a + zero, zero, zero)
    ref = reference_from_flat_outputs(t, flat, *heading(flat, "zero"), P)
    xs, us = simulate(P, FeedForward(), ref, DT)
    np.testing.assert_array_equal(us, ref.u[:, :-1])
    np.testing.assert_array_equal(xs, rollout(P, ref.x[:, 0], ref.u[:, :-1], DT))
    np.testing.assert_allclose(xs, ref.x, atol=1e-9)


def test_runaway_names_flight_and_time() -> None:
    ref = hover_reference(3, 15.0)
    u = np.full((3, 4), P.hover_thrust)
    u[1] = P.thrust_max  # thrust-to-weight 2: climbs at exactly g
    x0 = np.stack([hover_state((0.0, 0.0, 1.0))] * 3)
    labels = ["train/0", "train/1", "train/2"]
    # The physical criterion: 10 m from the reference (which holds z = 1 m) when g t^2 / 2 = 10.
    with pytest.raises(SimulationDiverged) as info:
        simulate(P, Constant(u), ref, DT, x0=x0, labels=labels, limits=LIMITS)
    msg = str(info.value)
    assert msg.startswith("flight train/1 diverged at t=") and "position error 10" in msg and "> 10 m" in msg
    t_cross = np.sqrt(2 * 10.0 / P.gravity)
    t_report = float(re.search(r"t=([0-9.]+) s", msg).group(1))
    assert t_cross <= t_report + 0.005 and t_report <= t_cross + DT + 0.005
    # Without it only the numerical guard: |p_z| = 1 + g t^2 / 2 passes 1e3 m.
    with pytest.raises(SimulationDiverged) as info:
        simulate(P, Constant(u), ref, DT, x0=x0, labels=labels)
    msg = str(info.value)
    assert "runaway position (max |.| = 1e+03)" in msg
    t_report = float(re.search(r"t=([0-9.]+) s", msg).group(1))
    assert abs(t_report - np.sqrt(2 * 999.0 / P.gravity)) <= DT + 0.005


def test_divergence_criterion_each_bound() -> None:
    ref = hover_reference(4, 1.0, position=(0.0, 0.0, 0.0))
    x = np.stack([hover_state()] * 4)
    x[0, 0] = 9.99  # inside every bound
    x[1, 0:3] = [6.0, 6.0, 6.0]  # |e| = 10.39 m
    x[2, 10:13] = [20.0, 20.0, 10.0]  # |omega| = 30 rad/s
    # Rotated by 100 deg about x: the thrust axis is 100 deg from the reference's.
    angle = np.radians(100.0)
    x[3, 6:10] = [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]
    limits = DivergenceLimits(position_error=10.0, tilt=np.radians(90.0), angular_velocity=29.0)
    bad = _out_of_bounds(x, ref.x[:, 0], limits)
    assert bad.tolist() == [False, True, True, True]
    assert _reason(x[1], ref.x[1, 0], limits) == "position error 10.39 m > 10 m"
    assert _reason(x[2], ref.x[2, 0], limits) == "body rate 30 rad/s > 29 rad/s"
    assert _reason(x[3], ref.x[3, 0], limits) == "tilt from the reference 100 deg > 90 deg"
    # The tilt is measured against the reference's thrust axis, not the vertical: a reference
    # tilted as much as the vehicle is no divergence.
    assert not _out_of_bounds(x[3:], x[3:], limits).any()
    # A heading (yaw) error alone leaves the thrust axis where it is.
    x_yaw = hover_state(yaw=3.0)[None]
    assert not _out_of_bounds(x_yaw, ref.x[:1, 0], limits).any()


def test_non_finite_state_names_flight_and_time() -> None:
    ref = hover_reference(3, 2.0)
    u = np.full((3, 4), P.hover_thrust)
    with pytest.raises(SimulationDiverged, match=r"^flight 2 diverged at t=0\.51 s: non-finite state$"):
        simulate(P, Constant(u, nan_vehicle=2, nan_step=50), ref, DT)


def test_simulate_rejects_mismatched_step_and_labels() -> None:
    ref = hover_reference(2, 0.5)
    with pytest.raises(ConfigError) as info:
        simulate(P, GeometricPD(P), ref, 0.02)
    assert info.value.key == "dt"
    with pytest.raises(ValueError, match="labels"):
        simulate(P, GeometricPD(P), ref, DT, labels=["a"])


# ---------------------------------------------------------------------------------- Validation

@pytest.mark.parametrize(
    ("obj", "key"),
    [
        (GeometricPD(P, position_omega_n=0.0), "position_omega_n"),
        (GeometricPD(P, attitude_zeta=-0.5), "attitude_zeta"),
        (CascadedPID(P, DT, position_kp=-1.0), "position_kp"),
        (CascadedPID(P, DT, attitude_ki=-1.0), "attitude_ki"),
        (CascadedPID(P, DT, max_tilt=2.0), "max_tilt"),
        (CascadedPID(P, 0.0), "dt"),
        (Excitation(amplitude=-0.1), "amplitude"),
        (Excitation(amplitude=0.1, hold_steps=0), "hold_steps"),
        (Excitation(amplitude=0.1, hold_steps=2.5), "hold_steps"),
        (Excitation(amplitude=0.1, distribution="pink"), "distribution"),
        (DivergenceLimits(10.0, 1.0, 0.0), "angular_velocity"),
        (DivergenceLimits(0.0, 1.0, 1.0), "position_error"),
        (DivergenceLimits(1.0, 4.0, 1.0), "tilt"),
    ],
)
def test_validation_errors(obj, key) -> None:
    with pytest.raises(ConfigError) as info:
        obj.validate()
    assert info.value.key == key
    assert "\n" not in str(info.value)


def test_defaults_validate() -> None:
    for obj in (GeometricPD(P), CascadedPID(P, DT), Excitation(), Excitation(0.05, 5, "gaussian"), LIMITS):
        obj.validate()
