"""The world model (pipeline/world.py) against independent truths: the Dryden PSD, the first-order
motor solution, the drag formula and its analytic velocity decay, the sensor errors' statistics,
the latency shift, the payload's and the fault's effect; the ideal world flies today's bytes."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy import integrate, signal
from scipy.spatial.transform import Rotation

from pipeline.controllers import GeometricPD
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.errors import ConfigError
from pipeline.simulation import fly, simulate
from pipeline.trajectories import hover_reference
from pipeline.world import (
    DrydenScales, Motors, MotorFault, Payload, Sensors, Wind, World, discretise, drag_force,
)

CONF = Path(__file__).resolve().parent.parent / "conf" / "world"
PARAMS = QuadrotorParams()
DT = 0.01


def _world(name: str) -> World:
    return World.from_config(OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml")))


class _Sequence:
    """A controller that plays given thrusts (K, N, 4), one step per call, and records what it saw."""

    def __init__(self, u: np.ndarray) -> None:
        self.u, self.k, self.seen = u, 0, []

    def reset(self, n_vehicles: int) -> None:
        self.k = 0

    def __call__(self, x, ref):
        self.seen.append(np.array(x))
        self.k += 1
        return self.u[:, self.k - 1].copy()


def _open_loop(world: World, u: np.ndarray, x0: np.ndarray, seed=(0,)):
    n_flights, n_steps = u.shape[:2]
    ref = hover_reference(n_flights, n_steps, DT, PARAMS)
    controller = _Sequence(u)
    x, u_cmd, rec = fly(PARAMS, controller, ref, DT, x0=x0, labels=[f"f{i}" for i in range(n_flights)],
                        world=world, world_seed=seed)
    return x, u_cmd, rec, controller


def test_the_config_options_load_and_only_ideal_is_ideal():
    assert _world("ideal").ideal
    realistic = _world("realistic")
    assert not realistic.ideal
    assert realistic.motors.time_constant == 0.03 and realistic.latency_steps == 1


@pytest.mark.parametrize("change, key", [
    ({"latency_steps": -1}, "latency_steps"),
    ({"motors": {"time_constant": -0.01}}, "motors.time_constant"),
    ({"wind": {"speed": 0.0, "turbulence": True}}, "wind.turbulence"),
    ({"motor_fault": {"motor": 4}}, "motor_fault.motor"),
    ({"motor_fault": {"efficiency": 1.5}}, "motor_fault.efficiency"),
    ({"sensors": {"noise": {"position": -1.0}}}, "sensors.noise.position"),
    ({"drag": [0.1, 0.1]}, "drag"),
    ({"gusts": 1.0}, "gusts"),
])
def test_bad_values_name_their_key(change, key):
    cfg = OmegaConf.to_container(OmegaConf.merge(OmegaConf.load(CONF / "realistic.yaml"), change))
    with pytest.raises(ConfigError) as err:
        World.from_config(cfg)
    assert err.value.key == key


def test_turbulence_sample_psd_matches_the_dryden_psd():
    """Welch's estimate over 40 flights of 820 s against MIL-F-8785C's PSDs, per axis, in the band
    around the corner frequencies (0.2 and 1.6 rad/s); the sample variance against sigma^2."""
    dt, n_steps, n_flights = 0.05, 2**14, 40
    world = World(wind=Wind(speed=5.0, direction_deg=0.0, turbulence=True))
    real = world.realise((7,), [str(i) for i in range(n_flights)], n_steps, dt)
    gust = real.wind - np.array([5.0, 0.0, 0.0])  # along the wind: x; across: y; vertical: z
    scales = world.wind.scales
    f, s = signal.welch(gust, fs=1.0 / dt, nperseg=2048, axis=0)
    omega = 2.0 * math.pi * f
    estimate = s.mean(axis=1).T / (2.0 * math.pi)  # one-sided per rad/s
    band = (omega > 0.1) & (omega < 10.0)
    truth = scales.psd(omega[band], 5.0)
    ratio = estimate[:, band] / truth
    assert np.all(np.abs(np.log(ratio)) < 0.3), ratio.min(axis=1)
    assert np.all(np.abs(np.mean(np.log(ratio), axis=1)) < 0.06)
    var = gust.reshape(-1, 3).var(axis=0)
    np.testing.assert_allclose(var, np.square(scales.sigma), rtol=0.1)


def test_dryden_scales_follow_the_low_altitude_formulas():
    scales = DrydenScales.low_altitude(10.0, 50 * 0.3048)
    h = 50.0
    np.testing.assert_allclose(scales.length, np.array([h / (0.177 + 0.000823 * h) ** 1.2] * 2 + [h]) * 0.3048)
    np.testing.assert_allclose(scales.sigma[2], 1.0)
    np.testing.assert_allclose(scales.sigma[0], 1.0 / (0.177 + 0.000823 * h) ** 0.4)
    # Each PSD integrates to sigma^2 over [0, inf).
    for axis in range(3):
        total, _ = integrate.quad(lambda w: scales.psd(np.array([w]), 7.0)[axis, 0], 0, np.inf, limit=200)
        assert total == pytest.approx(scales.sigma[axis] ** 2, rel=1e-6)


def test_discretisation_keeps_the_stationary_covariance():
    """P = Phi P Phi^T + Q: the discrete process started stationary stays so (Van Loan's Q)."""
    for A, B, _ in DrydenScales.low_altitude(5.0, 3.048).filters(5.0):
        phi, q, p = discretise(A, B, 0.01)
        np.testing.assert_allclose(phi @ p @ phi.T + q, p, rtol=1e-10, atol=1e-14)


def test_motor_step_response_is_the_first_order_solution():
    """Thrust a, then b: the rotors follow omega(t) = w_b + (w_a - w_b) e^(-t / tau); each step's
    thrust is the mean of k_f omega^2 over it (numerical quadrature of the analytic solution)."""
    motors = Motors(time_constant=0.03, thrust_coefficient=1e-7)
    world = World(motors=motors)
    n_steps = 30
    u = np.full((1, n_steps, 4), 0.3)
    u[:, 1:] = 0.6
    _, _, rec, _ = _open_loop(world, u, hover_state()[None])
    w_a, w_b = math.sqrt(0.3 / 1e-7), math.sqrt(0.6 / 1e-7)
    omega = lambda t: w_b + (w_a - w_b) * math.exp(-t / 0.03)  # noqa: E731, t from step 1
    expected = [0.3] + [integrate.quad(lambda t: 1e-7 * omega(t) ** 2, (k - 1) * DT, k * DT)[0] / DT
                        for k in range(1, n_steps)]
    np.testing.assert_allclose(rec.u_applied[0, :, 0], expected, rtol=1e-12)
    speed, _ = motors.step(np.array([w_a]), np.array([w_b]), 0.05)
    assert speed[0] == pytest.approx(omega(0.05), rel=1e-14)


def test_rotor_speed_limits_bound_the_thrust():
    motors = Motors(time_constant=0.0, thrust_coefficient=1e-7, speed_max=2000.0)
    _, thrust = motors.step(np.zeros(4), motors.commanded_speed(np.full(4, 0.8), PARAMS), DT)
    np.testing.assert_allclose(thrust, 1e-7 * 2000.0**2)


def test_drag_force_is_the_body_frame_formula():
    rng = np.random.default_rng(3)
    n = 50
    rot = Rotation.random(n, random_state=4)
    x = np.zeros((n, 13))
    x[:, 3:6] = rng.normal(size=(n, 3))
    q = rot.as_quat()  # scipy: (x, y, z, w)
    x[:, 6], x[:, 7:10] = q[:, 3], q[:, 0:3]
    wind = rng.normal(size=(n, 3))
    d = np.array([0.1, 0.2, 0.05])
    body = rot.apply(x[:, 3:6] - wind, inverse=True)
    np.testing.assert_allclose(drag_force(x, wind, d), rot.apply(-d * body), atol=1e-15)


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_drag_relaxes_the_velocity_to_the_wind_exponentially(yaw):
    """Level hover thrust, a steady wind and drag d along the body axes: in the body frame each
    velocity component relaxes as w_b (1 - e^(-d t / m)) + v_b0 e^(-d t / m); drag acts in calm
    air too (the velocity of the yawed vehicle starts non-zero)."""
    d = (0.1, 0.2, 0.05)
    wind = np.array([3.0, -1.0, 0.0])
    world = World(wind=Wind(speed=float(np.hypot(*wind[:2])), direction_deg=math.degrees(math.atan2(wind[1], wind[0]))),
                  drag=d)
    n_steps = 300
    x0 = hover_state(yaw=yaw)
    x0[3:6] = [0.0, 1.0, 0.0]
    u = np.full((1, n_steps, 4), PARAMS.hover_thrust)
    x, _, _, _ = _open_loop(world, u, x0[None])
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.arange(n_steps + 1) * DT
    decay = np.exp(-np.outer(t, d) / PARAMS.mass)
    v_body = (r.T @ wind) * (1.0 - decay) + (r.T @ x0[3:6]) * decay
    np.testing.assert_allclose(x[0, :, 3:6], v_body @ r.T, atol=1e-9)


def test_sensor_errors_have_their_statistics():
    """White noise: zero mean, the configured std; bias: a random walk, variance walk^2 t."""
    sensors = Sensors(noise=dict(position=0.005, velocity=0.01, attitude=0.0, angular_velocity=0.02),
                      bias_walk=dict(position=0.0, velocity=0.0, attitude=0.003, angular_velocity=0.0))
    rng = np.random.default_rng(11)
    dt, n = 0.01, 401
    e = np.stack([sensors.offsets(rng, n, dt) for _ in range(3000)])  # (flights, steps, 12)
    for cols, std in ((slice(0, 3), 0.005), (slice(3, 6), 0.01), (slice(9, 12), 0.02)):
        v = e[:, :, cols]
        assert abs(v.mean()) < 4 * std / math.sqrt(v.size)
        assert v.std() == pytest.approx(std, rel=0.01)
    bias = e[:, :, 6:9]
    np.testing.assert_array_equal(bias[:, 0], 0.0)
    for k in (100, 200, 400):
        # The sample variance of 9000 draws is within ~3 % (1 sigma 1.5 %) of walk^2 k dt.
        assert bias[:, k].var() == pytest.approx(0.003**2 * k * dt, rel=0.05)
    # Independent increments: the bias change over 100..400 is uncorrelated with the bias at 100.
    assert abs(np.corrcoef(bias[:, 100].ravel(), (bias[:, 400] - bias[:, 100]).ravel())[0, 1]) < 0.05


def test_controllers_see_the_measured_state_and_the_record_keeps_both():
    world = _world("realistic")
    n_steps = 50
    u = np.full((2, n_steps, 4), PARAMS.hover_thrust)
    x, _, rec, controller = _open_loop(world, u, np.stack([hover_state()] * 2))
    seen = np.stack(controller.seen, axis=1)
    np.testing.assert_array_equal(seen, rec.x_measured[:, :n_steps])
    assert not np.array_equal(rec.x_measured, x)
    np.testing.assert_allclose(np.linalg.norm(rec.x_measured[..., 6:10], axis=-1), 1.0, atol=1e-14)
    err = rec.x_measured[..., 0:3] - x[..., 0:3]
    assert 0.002 < err.std() < 0.01


def test_flights_draw_from_their_own_seed():
    """A flight's wind and noise depend on its label and the seed, not on the other flights."""
    world = _world("realistic")
    one = world.realise((0, 5), ["b"], 100, DT)
    two = world.realise((0, 5), ["a", "b"], 100, DT)
    np.testing.assert_array_equal(one.wind[:, 0], two.wind[:, 1])
    np.testing.assert_array_equal(one.offsets[:, 0], two.offsets[:, 1])
    assert not np.array_equal(two.wind[:, 0], two.wind[:, 1])


@pytest.mark.parametrize("latency", [1, 3])
def test_latency_shifts_the_applied_input_by_whole_steps(latency):
    n_steps = 20
    u = PARAMS.hover_thrust + 1e-3 * np.arange(n_steps)[None, :, None] * np.array([1.0, 2.0, 3.0, 4.0])
    _, u_cmd, rec, _ = _open_loop(World(latency_steps=latency), u, hover_state()[None])
    np.testing.assert_array_equal(u_cmd, u)
    np.testing.assert_array_equal(rec.u_applied[:, latency:], u[:, :-latency])
    np.testing.assert_array_equal(rec.u_applied[:, :latency], np.repeat(u[:, :1], latency, axis=1))


def test_payload_step_and_motor_fault():
    """From the payload time the hover thrust of the nominal vehicle leaves it accelerating down at
    g dm / (m + dm); from the fault time one motor gives its efficiency's share of the thrust."""
    dm = 0.054
    world = World(payload=Payload(time=0.5, mass=dm, inertia=(1e-5, 1e-5, 2e-5)),
                  motor_fault=MotorFault(time=0.2, motor=2, efficiency=0.8))
    u = np.full((1, 100, 4), PARAMS.hover_thrust)
    _, _, rec, _ = _open_loop(world, u, hover_state()[None])
    np.testing.assert_array_equal(rec.u_applied[0, :20], PARAMS.hover_thrust)
    np.testing.assert_allclose(rec.u_applied[0, 20:, 2], 0.8 * PARAMS.hover_thrust)
    # Without the fault, the payload alone: free of torques, a pure vertical acceleration.
    world = dataclasses.replace(world, motor_fault=MotorFault())
    x, _, _, _ = _open_loop(world, u, hover_state()[None])
    np.testing.assert_allclose(x[0, :51, 5], 0.0, atol=1e-15)
    t = np.arange(51) * DT
    np.testing.assert_allclose(x[0, 50:, 5], -PARAMS.gravity * dm / (PARAMS.mass + dm) * t, rtol=1e-9)


def test_the_ideal_world_flies_the_rigid_body_bit_for_bit():
    """world=ideal (and any world whose effects are all neutral) changes no bit of a closed loop."""
    ref = hover_reference(3, 200, DT, PARAMS, yaw=np.array([0.0, 1.0, -2.0]))
    x0 = ref.x[:, 0].copy()
    x0[:, 0:3] += [[0.3, 0.0, 0.0], [0.0, -0.2, 0.1], [0.1, 0.1, 0.1]]
    base = simulate(PARAMS, GeometricPD(PARAMS), ref, DT, x0=x0)
    for world in (_world("ideal"), World(name="calm", wind=Wind(speed=4.0), motors=Motors(thrust_coefficient=3e-8))):
        assert world.ideal
        got = simulate(PARAMS, GeometricPD(PARAMS), ref, DT, x0=x0, world=world, world_seed=(1,))
        for a, b in zip(base, got):
            assert a.tobytes() == b.tobytes()


def test_realistic_records_keep_the_true_and_the_measured_state(tmp_path):
    """experiment=realistic: ``x`` holds the measured states, ``x_true`` the truth, ``u`` the rotor
    thrusts beside the commanded ones; the MCAP carries both states; world=ideal adds no key."""
    from mcap.reader import make_reader
    from test_stages import run_stage

    run_stage("simulate", tmp_path / "real", "experiment=realistic")
    run_stage("simulate", tmp_path / "ideal")
    real = np.load(tmp_path / "real" / "simulate" / "trajectories.npz")
    ideal = np.load(tmp_path / "ideal" / "simulate" / "trajectories.npz")
    assert {"x_true", "u_commanded", "u_applied"} <= set(real.files)
    assert not {"x_true", "u_commanded", "u_applied"} & set(ideal.files)
    err = real["x"][..., 0:3] - real["x_true"][..., 0:3]
    assert 0.003 < err.std() < 0.02
    np.testing.assert_array_equal(real["u"], real["u_applied"])
    assert not np.array_equal(real["u"], real["u_commanded"])
    with open(tmp_path / "real" / "simulate" / "trajectories.mcap", "rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    label = str(real["labels"][0])
    assert {f"/flight/{label}/state", f"/flight/{label}/measured"} <= topics
