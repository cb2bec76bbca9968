"""Reference trajectories: analytic derivatives, flatness map, feedforward, sampling and validation."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.dynamics import QuadrotorParams, state_derivative
from pipeline.errors import ConfigError, DataError
from pipeline.rotation import quat_to_rotmat, vee
from pipeline.simulation import rollout
from pipeline.trajectories import (
    YAW_MODES,
    FlatOutputs,
    HelixFamily,
    LemniscateFamily,
    MultisineFamily,
    flight_cases,
    hover_reference,
    sample_flight_set,
    get_family,
    heading,
    reference_from_flat_outputs,
    sample_references,
    time_grid,
)

P = QuadrotorParams()
DT = 0.01


@pytest.fixture(scope="module", params=["zero", "tangent"])
def ref(request):
    return sample_references("helix", 4, np.random.default_rng(11), duration=10.0, dt=DT, yaw_mode=request.param)


def central_difference(y: np.ndarray) -> np.ndarray:
    return (y[:, 2:] - y[:, :-2]) / (2 * DT)


def test_shapes_and_time_grid(ref) -> None:
    assert ref.t.shape == (1001,) and ref.n_steps == 1000 and ref.n_flights == 4
    assert ref.x.shape == (4, 1001, 13) and ref.u.shape == (4, 1001, 4)
    assert ref.acc.shape == ref.jerk.shape == (4, 1001, 3)
    assert ref.dt == pytest.approx(DT)
    sample = ref.sample(7)
    np.testing.assert_array_equal(sample.x, ref.x[:, 7])
    np.testing.assert_array_equal(sample.acc, ref.acc[:, 7])
    np.testing.assert_array_equal(sample.u, ref.u[:, 7])


def test_derivatives_are_consistent_by_finite_differences(ref) -> None:
    # Central differences are exact up to O(dt^2 * next derivative): a few 1e-5 here.
    np.testing.assert_allclose(central_difference(ref.x[..., 0:3]), ref.x[:, 1:-1, 3:6], atol=5e-5)
    np.testing.assert_allclose(central_difference(ref.x[..., 3:6]), ref.acc[:, 1:-1], atol=5e-5)
    np.testing.assert_allclose(central_difference(ref.acc), ref.jerk[:, 1:-1], atol=5e-5)


def test_helix_snap_is_the_derivative_of_jerk() -> None:
    t = time_grid(5.0, DT)
    family = HelixFamily()
    flights = family.sample_params(3, np.random.default_rng(2))
    flat = family.flat_outputs(t, flights, 5.0)
    np.testing.assert_allclose(central_difference(flat.j), flat.s[:, 1:-1], atol=5e-5)


def test_body_rates_match_the_attitude_by_finite_differences(ref) -> None:
    rot = quat_to_rotmat(ref.x[..., 6:10])
    omega_fd = vee(np.swapaxes(rot[:, 1:-1], -1, -2) @ central_difference(rot))
    np.testing.assert_allclose(omega_fd, ref.x[:, 1:-1, 10:13], atol=2e-5)
    assert np.max(np.abs(ref.x[..., 10:13])) > 1e-2  # the rates are not trivially zero


def test_attitude_aligns_thrust_with_acceleration_and_follows_heading(ref) -> None:
    rot = quat_to_rotmat(ref.x[..., 6:10])
    force = ref.acc + [0.0, 0.0, P.gravity]
    np.testing.assert_allclose(rot[..., 2], force / np.linalg.norm(force, axis=-1, keepdims=True), atol=1e-12)
    # Lee's heading convention: the body y axis is normal to the commanded heading b1c and the
    # body x axis points along it.
    psi = 0.0 if ref.describe[0]["yaw_mode"] == "zero" else np.arctan2(ref.x[..., 4], ref.x[..., 3])
    b1c = np.stack(np.broadcast_arrays(np.cos(psi), np.sin(psi), 0.0), axis=-1)
    np.testing.assert_allclose(np.sum(rot[..., 1] * b1c, axis=-1), 0.0, atol=1e-12)
    assert np.all(np.sum(rot[..., 0] * b1c, axis=-1) > 0.9)
    np.testing.assert_allclose(np.linalg.norm(ref.x[..., 6:10], axis=-1), 1.0, atol=1e-14)


def test_reference_quaternion_has_no_sign_jumps(ref) -> None:
    dots = np.sum(ref.x[:, 1:, 6:10] * ref.x[:, :-1, 6:10], axis=-1)
    assert np.all(dots > 0.99)


def test_feedforward_makes_the_reference_a_solution_of_the_model(ref) -> None:
    # f(x_ref, u_ref) = d x_ref / dt on every component, angular acceleration included.
    xdot = state_derivative(ref.x.reshape(-1, 13), ref.u.reshape(-1, 4), P).reshape(ref.x.shape)
    np.testing.assert_allclose(xdot[:, 1:-1], central_difference(ref.x), atol=5e-5)


@pytest.mark.parametrize(
    ("yaw_mode", "accel"),
    [
        ("zero", (0.0, 0.0, 0.0)),
        ("tangent", (0.0, 0.0, 0.0)),
        ("zero", (0.8, -0.5, 0.3)),
        ("tangent", (0.8, 0.4, 0.3)),  # horizontally along v0: the heading stays constant
    ],
)
def test_feedforward_flies_straight_lines_open_loop(yaw_mode, accel) -> None:
    # Constant velocity (hover thrust, level) and constant acceleration (constant tilt): the
    # open-loop feedforward must keep the real model exactly on the line.
    t = time_grid(5.0, DT)
    v0, a0 = np.array([1.0, 0.5, -0.2]), np.array(accel)
    tt = t[None, :, None]
    flat = FlatOutputs(
        p=np.array([0.3, -1.0, 2.0]) + v0 * tt + 0.5 * a0 * tt**2,
        v=v0 + a0 * tt + 0 * tt,
        a=np.broadcast_to(a0, (1, t.size, 3)).copy(),
        j=np.zeros((1, t.size, 3)),
        s=np.zeros((1, t.size, 3)),
    )
    ref = reference_from_flat_outputs(t, flat, *heading(flat, yaw_mode), P)
    if not any(accel):
        np.testing.assert_allclose(ref.u, P.hover_thrust, rtol=1e-14)
    xs = rollout(P, ref.x[:, 0], ref.u[:, :-1], DT)
    np.testing.assert_allclose(xs, ref.x, atol=1e-9)


def test_helix_geometry_matches_drawn_parameters() -> None:
    ref = sample_references("helix", 6, np.random.default_rng(3), duration=30.0, dt=DT)
    for i, d in enumerate(ref.describe):
        assert 1.0 <= d["radius"] <= 5.0 and 1.0 <= d["height"] <= 6.0 and 0.3 <= d["angular_rate"] <= 0.8
        np.testing.assert_allclose(np.hypot(ref.x[i, :, 0], ref.x[i, :, 1]), d["radius"], rtol=1e-12)
        assert ref.x[i, -1, 2] - ref.x[i, 0, 2] == pytest.approx(d["height"], rel=1e-12)
        turned = np.unwrap(np.arctan2(ref.x[i, :, 1], ref.x[i, :, 0]))
        assert turned[-1] - turned[0] == pytest.approx(d["angular_rate"] * 30.0, rel=1e-9)
        assert d["family"] == "helix" and d["yaw_mode"] == "zero"


def test_sampling_is_seeded() -> None:
    a = sample_references("helix", 3, np.random.default_rng(5), duration=1.0)
    b = sample_references("helix", 3, np.random.default_rng(5), duration=1.0)
    c = sample_references("helix", 3, np.random.default_rng(6), duration=1.0)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.describe == b.describe
    assert not np.allclose(a.x, c.x)


def test_range_overrides_accept_config_lists() -> None:
    ref = sample_references("helix", 5, np.random.default_rng(0), duration=1.0, radius=[2.0, 2.0], height=[0.0, 0.0])
    assert all(d["radius"] == 2.0 and d["height"] == 0.0 for d in ref.describe)
    assert HelixFamily(radius=[1, 2]) == HelixFamily(radius=(1, 2))


def test_vertical_climb_has_undefined_tangent_heading_set_to_zero() -> None:
    ref = sample_references("helix", 2, np.random.default_rng(0), duration=2.0, radius=(0.0, 0.0), yaw_mode="tangent")
    assert np.all(np.isfinite(ref.x))
    # Straight up: level, unrotated and at rest in attitude.
    np.testing.assert_allclose(ref.x[..., 6:10], np.broadcast_to([1.0, 0, 0, 0], ref.x[..., 6:10].shape), atol=1e-15)
    np.testing.assert_allclose(ref.x[..., 10:13], 0.0, atol=1e-15)


def test_free_fall_reference_is_rejected() -> None:
    t = time_grid(1.0, DT)
    a = np.broadcast_to([0.0, 0.0, -P.gravity], (1, t.size, 3)).copy()
    zero = np.zeros_like(a)
    flat = FlatOutputs(zero, zero, a, zero, zero)
    with pytest.raises(DataError, match="free fall"):
        reference_from_flat_outputs(t, flat, *heading(flat, "zero"), P)


@pytest.mark.parametrize(
    ("call", "key", "text"),
    [
        (lambda: HelixFamily(radius=(5.0, 1.0)).validate(), "radius", "inverted range [5, 1]"),
        (lambda: HelixFamily(height=(-1.0, 2.0)).validate(), "height", "must be >= 0"),
        (lambda: HelixFamily(angular_rate=(0.1, float("inf"))).validate(), "angular_rate", "finite"),
        (lambda: HelixFamily(radius=(1.0,)).validate(), "radius", "range [lo, hi]"),
        (lambda: get_family("spiral"), "family", "unknown trajectory family 'spiral'; valid: helix, lemniscate, multisine"),
        (lambda: sample_references("helix", 1, np.random.default_rng(0), yaw_mode="spin"), "yaw_mode",
         "valid: zero, constant, tangent, sweep"),
        (lambda: sample_references("helix", 1, np.random.default_rng(0), yaw_mode="sweep", sweep_rate=(0.3, 0.1)),
         "sweep_rate", "inverted"),
        (lambda: MultisineFamily(cruise_speed=(0.0, 1.0)).validate(), "cruise_speed", "must be > 0"),
        (lambda: MultisineFamily(n_components=0).validate(), "n_components", ">= 1"),
        (lambda: MultisineFamily(max_wobble=1.0).validate(), "max_wobble", "[0, 1)"),
        (lambda: LemniscateFamily(aspect=(1.0, 0.5)).validate(), "aspect", "inverted"),
        (lambda: flight_cases({"helix": {"family": "helix", "params": {}}}, ["helx"], ["zero"], 1), "families",
         "unknown family 'helx'; valid: helix"),
        (lambda: flight_cases({"helix": {"family": "helix", "params": {}}}, ["helix"], ["zero", "zero"], 1),
         "yaw_modes", "twice"),
        (lambda: flight_cases({"h": {"family": "spiral", "params": {}}}, ["h"], ["zero"], 1), "families.h.family",
         "unknown trajectory family"),
        (lambda: sample_references("helix", 1, np.random.default_rng(0), radius=(3, 2)), "radius", "inverted"),
        (lambda: sample_references("helix", 1, np.random.default_rng(0), pitch=(1, 2)), "pitch", "valid: radius"),
        (lambda: time_grid(0.0, DT), "duration", "must be > 0"),
        (lambda: time_grid(0.001, DT), "duration", "at least one step"),
    ],
)
def test_validation_errors(call, key, text) -> None:
    with pytest.raises(ConfigError) as info:
        call()
    assert info.value.key == key
    assert text in info.value.message


FAMILY_RANGES = {
    "helix": {}, "fast_helix": {"radius": (1.0, 3.0), "angular_rate": (1.0, 1.5)}, "lemniscate": {}, "multisine": {},
}


def _rk4_with_varying_input(x, u0, uh, u1, dt):
    f = lambda x, u: state_derivative(x, u, P)  # noqa: E731
    k1 = f(x, u0)
    k2 = f(x + 0.5 * dt * k1, uh)
    k3 = f(x + 0.5 * dt * k2, uh)
    k4 = f(x + dt * k3, u1)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("yaw_mode", YAW_MODES)
@pytest.mark.parametrize("name", list(FAMILY_RANGES))
def test_every_family_is_differentially_flat(name, yaw_mode) -> None:
    """The feedforward thrusts fly the model along the reference: one RK4 step from x_ref(t_k) with
    u_ref at t_k, t_k + dt/2, t_k + dt lands on x_ref(t_k + dt) to O(dt^5), every state component
    (snap and the heading's second derivative enter through the torque)."""
    family = "helix" if name == "fast_helix" else name
    ref = sample_references(family, 3, np.random.default_rng(4), duration=4.0, dt=DT / 2, yaw_mode=yaw_mode,
                            **FAMILY_RANGES[name])
    x, u = ref.x.reshape(-1, 13), None
    x0, x1 = ref.x[:, :-2:2].reshape(-1, 13), ref.x[:, 2::2].reshape(-1, 13)
    u0, uh, u1 = (ref.u[:, k::2][:, : ref.x[:, :-2:2].shape[1]].reshape(-1, 4) for k in (0, 1, 2))
    step = _rk4_with_varying_input(x0, u0, uh, u1, DT)
    assert np.max(np.abs(step - x1)) < 1e-8
    assert np.max(np.abs(ref.x[..., 3:6])) > 0.3  # it moves
    del x, u


def test_heading_modes() -> None:
    t = time_grid(20.0, DT)
    refs = {m: sample_references("lemniscate", 4, np.random.default_rng(9), duration=20.0, dt=DT, yaw_mode=m,
                                 sweep_rate=(0.1, 0.3)) for m in YAW_MODES}
    # The path never depends on the heading mode; the heading follows its rule.
    for m in YAW_MODES:
        np.testing.assert_array_equal(refs[m].x[..., 0:6], refs["zero"].x[..., 0:6])
    rot = {m: quat_to_rotmat(r.x[..., 6:10]) for m, r in refs.items()}
    heading_of = lambda m: np.unwrap(np.arctan2(rot[m][..., 1, 0], rot[m][..., 0, 0]), axis=-1)  # noqa: E731
    yaw0 = np.array([d["yaw0"] for d in refs["constant"].describe])
    assert np.all((-np.pi <= yaw0) & (yaw0 < np.pi)) and np.ptp(yaw0) > 0.5
    # Lee's heading: the body x axis is b1c projected, so the heading of R is psi up to the tilt term.
    np.testing.assert_allclose(np.sin(heading_of("constant") - yaw0[:, None]), 0, atol=0.1)
    rates = np.array([d["yaw_rate"] for d in refs["sweep"].describe])
    assert np.all((0.1 <= np.abs(rates)) & (np.abs(rates) <= 0.3))
    turned = heading_of("sweep")[:, -1] - heading_of("sweep")[:, 0]
    np.testing.assert_allclose(turned, rates * t[-1], atol=0.1)
    np.testing.assert_allclose(refs["sweep"].x[..., 12].mean(axis=1), rates, atol=0.02)
    v = refs["tangent"].x[..., 3:5]
    body_x = rot["tangent"][..., 0:2, 0]
    cos = np.sum(body_x * v, axis=-1) / np.linalg.norm(v, axis=-1) / np.linalg.norm(body_x, axis=-1)
    assert np.all(cos > 0.99)


def test_multisine_speed_never_vanishes_and_lemniscate_is_a_figure_eight() -> None:
    ref = sample_references("multisine", 20, np.random.default_rng(1), duration=30.0, dt=DT)
    speed = np.hypot(ref.x[..., 3], ref.x[..., 4])
    v0 = np.array([np.hypot(*d["v0"][:2]) for d in ref.describe])
    assert np.all(speed >= (1 - 0.7) * v0[:, None] - 1e-12)
    assert np.ptp(ref.x[..., 2], axis=1).min() > 0.1  # it climbs and sinks
    lem = sample_references("lemniscate", 3, np.random.default_rng(2), duration=30.0, dt=DT, height=(0.0, 0.0))
    for i, d in enumerate(lem.describe):
        c, s = np.cos(d["orientation"]), np.sin(d["orientation"])
        along = c * lem.x[i, :, 0] + s * lem.x[i, :, 1]
        across = -s * lem.x[i, :, 0] + c * lem.x[i, :, 1]
        # Gerono: across = (b / 2) sin 2s = (b / a^2) along * a cos s, so across^2 = (b/a)^2 along^2 (1 - along^2/a^2).
        a, b = d["size"], d["size"] * d["aspect"]
        np.testing.assert_allclose(across**2, (b / a) ** 2 * along**2 * (1 - along**2 / a**2), atol=1e-12)


def test_flight_sets_draw_each_flight_from_its_own_stream() -> None:
    families = {"helix": {"family": "helix", "params": {}}, "fig8": {"family": "lemniscate", "params": {}}}
    small = sample_flight_set(flight_cases(families, ["helix"], ["zero"], 3), 0, 2, 2.0, DT, P)
    large = sample_flight_set(flight_cases(families, ["fig8", "helix"], ["zero", "tangent"], 5,
                                           counts={"fig8": 2}), 0, 2, 2.0, DT, P)
    assert [d["family"] for d in large.describe] == ["fig8"] * 4 + ["helix"] * 10
    assert large.describe[0]["generator"] == "lemniscate"
    # The first three helix/zero flights are the same whatever else is in the set.
    np.testing.assert_array_equal(large.x[4:7], small.x)
    other = sample_flight_set(flight_cases(families, ["helix"], ["zero"], 3), 1, 2, 2.0, DT, P)
    assert not np.allclose(other.x, small.x)


def test_hover_reference_per_trial_heading() -> None:
    yaw = np.array([0.0, 1.0, -3.0])
    ref = hover_reference(3, 5, DT, P, yaw=yaw)
    rot = quat_to_rotmat(ref.x[:, 0, 6:10])
    np.testing.assert_allclose(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]), yaw, atol=1e-15)
    assert ref.x.shape == (3, 6, 13) and np.all(ref.x[:, :, 0:6] == 0)
