"""The flight envelope: heading-frame symmetry, bootstrap intervals, the evaluation orchestration."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.controllers import CascadedPID, GeometricPD
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.evaluation import EvaluationSettings, Flights, Offsets, evaluate
from pipeline.lqr_control import KoopmanLQR, LocalLQR
from pipeline.metrics import bootstrap_mean_ci, signal_rms_by_group
from pipeline.observables import Lifting, from_frame, paper_observables, to_frame
from pipeline.prediction import predict_windows
from pipeline.rotation import quat_multiply
from pipeline.simulation import simulate, simulate_each
from pipeline.trajectories import Reference, hover_reference, sample_references

P = QuadrotorParams()
DT = 0.01


def rotate_translate(x: np.ndarray, angle: float, shift) -> np.ndarray:
    """States rotated by ``angle`` about world z and moved by ``shift`` (a symmetry of the dynamics)."""
    c, s = np.cos(angle), np.sin(angle)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = np.array(x, copy=True)
    out[..., 0:3] = x[..., 0:3] @ rz.T + np.asarray(shift)
    out[..., 3:6] = x[..., 3:6] @ rz.T
    out[..., 6:10] = quat_multiply(np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]), x[..., 6:10])
    return out


@pytest.fixture(scope="module")
def flights():
    ref = sample_references("lemniscate", 3, np.random.default_rng(3), duration=6.0, dt=DT, yaw_mode="tangent")
    x, u = simulate(P, GeometricPD(P), ref, DT)
    return ref, x, u


def test_frame_round_trip_and_anchor_coordinates(flights):
    _, x, _ = flights
    anchor = x[:, 100:101]
    xf = to_frame(x, anchor)
    np.testing.assert_allclose(from_frame(xf, anchor), x, atol=1e-14)
    # The anchor itself sits at the origin with no heading: q_z = 0, q_w >= 0.
    np.testing.assert_allclose(xf[:, 100, 0:3], 0.0, atol=1e-15)
    np.testing.assert_allclose(xf[:, 100, 9], 0.0, atol=1e-15)
    assert np.all(xf[:, 100, 6] > 0)
    # Distances, speeds and body rates are what they were.
    np.testing.assert_allclose(np.linalg.norm(xf[..., 0:3], axis=-1), np.linalg.norm(x[..., 0:3] - anchor[..., 0:3], axis=-1), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(xf[..., 3:6], axis=-1), np.linalg.norm(x[..., 3:6], axis=-1), atol=1e-12)
    np.testing.assert_array_equal(xf[..., 10:13], x[..., 10:13])


@pytest.mark.parametrize("angle", [0.7, -2.9, np.pi])
def test_heading_lifting_predicts_a_rotated_translated_flight_identically(flights, angle):
    """A flight and the same flight turned about z and moved: the same prediction, turned and moved."""
    _, x, u = flights
    lifting = Lifting.from_config(paper_observables(), dedup=True, frame="heading")
    rng = np.random.default_rng(0)
    p = lifting.dim
    A = np.eye(p) + 0.01 * rng.normal(size=(p, p)) / np.sqrt(p)
    B = 0.01 * rng.normal(size=(p, 4))
    traj, start = np.array([0, 1, 2, 1]), np.array([0, 50, 120, 300])
    y = rotate_translate(x, angle, [3.0, -7.0, 2.5])
    y[..., 6:10] *= -1.0  # the other sign of every quaternion: the same attitude
    pred_x, true_x = predict_windows(A, B, lifting.C, lifting, x, u, traj, start, 150)
    pred_y, true_y = predict_windows(A, B, lifting.C, lifting, y, u, traj, start, 150)
    expected = rotate_translate(pred_x, angle, [3.0, -7.0, 2.5])
    np.testing.assert_allclose(pred_y[..., 0:6], expected[..., 0:6], atol=1e-10)
    np.testing.assert_allclose(np.abs(np.sum(pred_y[..., 6:10] * expected[..., 6:10], axis=-1)),
                               np.sum(expected[..., 6:10] ** 2, axis=-1), atol=1e-10)
    np.testing.assert_allclose(pred_y[..., 10:13], expected[..., 10:13], atol=1e-10)
    # And a world-frame lifting does not have this symmetry.
    world = Lifting.from_config(paper_observables(), dedup=True)
    pw_x, _ = predict_windows(A, B, world.C, world, x, u, traj, start, 150)
    pw_y, _ = predict_windows(A, B, world.C, world, y, u, traj, start, 150)
    assert np.max(np.abs(pw_y[..., 0:3] - rotate_translate(pw_x, angle, [3.0, -7.0, 2.5])[..., 0:3])) > 1e-3


def test_heading_frame_controllers_are_equivariant():
    """Koopman-LQR (heading lifting) and local LQR command the same thrusts at any heading and place."""
    lifting = Lifting.from_config(paper_observables(), dedup=True, frame="heading")
    gain = np.random.default_rng(1).normal(size=(4, lifting.dim)) * 0.01
    ref = hover_reference(5, 1, DT, P).sample(0)
    rng = np.random.default_rng(2)
    x = ref.x + np.concatenate([rng.normal(size=(5, 6)) * 0.3, np.zeros((5, 7))], axis=1)
    x[:, 10:13] = rng.normal(size=(5, 3))
    moved = type(ref)(rotate_translate(ref.x, 1.3, [1.0, 2.0, 3.0]), ref.acc, ref.u)
    for controller in (KoopmanLQR(P, lifting, gain), LocalLQR(P, DT, 1e3 * np.eye(12), np.eye(4))):
        u0 = controller(x, ref)
        u1 = controller(rotate_translate(x, 1.3, [1.0, 2.0, 3.0]), moved)
        np.testing.assert_allclose(u1, u0, atol=1e-12)


def test_bootstrap_interval_covers_the_true_mean_at_its_level():
    """Normal samples of known mean: the 90 % interval covers it in about 90 % of repetitions."""
    rng = np.random.default_rng(7)
    hits = 0
    reps = 300
    for _ in range(reps):
        v = rng.normal(2.0, 1.5, size=40)
        low, high = bootstrap_mean_ci(v, n_boot=800, level=0.9, rng=rng)
        hits += low <= 2.0 <= high
        # Percentile interval ~ mean +- 1.645 sigma / sqrt(n).
        assert high - low == pytest.approx(2 * 1.645 * v.std() / np.sqrt(40), rel=0.2)
    assert 0.84 <= hits / reps <= 0.95


def test_cluster_bootstrap_resamples_flights_not_windows():
    """Ten identical windows per flight carry no more information than one: the same interval."""
    rng = np.random.default_rng(3)
    per_flight = rng.exponential(2.0, size=25)
    one = bootstrap_mean_ci(per_flight, n_boot=4000, rng=np.random.default_rng(0))
    ten = bootstrap_mean_ci(np.repeat(per_flight, 10), clusters=np.repeat(np.arange(25), 10), n_boot=4000,
                            rng=np.random.default_rng(0))
    np.testing.assert_allclose(ten, one, rtol=1e-12)
    naive = bootstrap_mean_ci(np.repeat(per_flight, 10), n_boot=4000, rng=np.random.default_rng(0))
    assert naive[1] - naive[0] < 0.5 * (one[1] - one[0])


def test_bootstrap_rejects_bad_input():
    from pipeline.errors import DataError
    with pytest.raises(DataError, match="finite"):
        bootstrap_mean_ci([1.0, np.nan])
    with pytest.raises(DataError, match="level"):
        bootstrap_mean_ci([1.0, 2.0], level=1.0)
    with pytest.raises(DataError, match="cluster labels"):
        bootstrap_mean_ci([1.0, 2.0], clusters=[0])


def test_signal_rms_by_group_hand_computed():
    x = np.zeros((2, 4, 13))
    x[..., 6] = 1.0
    x[0, :, 0] = 3.0
    x[1, :, 11] = [1.0, -1.0, 1.0, -1.0]
    s = signal_rms_by_group(x)
    np.testing.assert_allclose(s["position"], [np.sqrt(3.0), 0.0])
    np.testing.assert_allclose(s["angular_velocity"], [0.0, np.sqrt(1 / 3)])


class Runaway:
    """Hover thrust, but full thrust (climbing away) for the flights whose reference is at p_x > 0.5 m."""

    def reset(self, n):
        pass

    def __call__(self, x, ref):
        u = np.array(ref.u, copy=True)
        u[ref.x[:, 0] > 0.5] = P.thrust_max
        return u


def test_simulate_each_isolates_divergent_flights():
    ref = hover_reference(7, 1500, DT, P)
    x = np.array(ref.x)
    x[[2, 5], :, 0] = 1.0  # their references sit at p_x = 1 m
    ref = Reference(ref.t, x, ref.acc, ref.jerk, ref.u)
    flown, notes = simulate_each(P, Runaway(), ref, DT, labels=[f"f{i}" for i in range(7)])
    assert [f is None for f in flown] == [False, False, True, False, False, True, False]
    assert "flight f2 diverged at t=14." in notes[2] and notes[0] == ""
    np.testing.assert_allclose(flown[6][0][-1], ref.x[6, -1], atol=1e-9)


def test_evaluate_orchestration_takes_controller_builders():
    refs = [sample_references(f, 2, np.random.default_rng(i), duration=3.0, dt=DT, yaw_mode=m)
            for i, (f, m) in enumerate([("helix", "zero"), ("multisine", "constant")])]
    ref = Reference(refs[0].t, *(np.concatenate([getattr(r, k) for r in refs]) for k in ("x", "acc", "jerk", "u")))
    x, u = simulate(P, GeometricPD(P), ref, DT)
    flights = Flights(ref.t, x, u, ref, [f"f{i}" for i in range(4)], ["helix", "helix", "multisine", "multisine"],
                      ["zero", "zero", "constant", "constant"])
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}], frame="heading")
    A, B = np.eye(lifting.dim), np.zeros((lifting.dim, 4))  # predicts "nothing changes"
    built = []

    def pid():
        built.append("pid")
        return CascadedPID(P, DT)

    settings = EvaluationSettings(
        horizons=(20, 50), windows_per_flight=2, max_horizon=60, closed_loop_duration=1.0,
        closed_loop_offset=Offsets(0.1, 0.0, 0.05, 0.1), hover_trials=3, hover_duration=1.0,
        hover_offset=Offsets(0.1, 0.0, 0.05, 0.1), hover_random_heading=True, success_position=10.0,
        success_attitude=1.0, n_bootstrap=100, confidence=0.95, small_signal={"euler": 0.2})
    result = evaluate(A, B, lifting.C, lifting, flights, P, DT, settings, {"pid": pid}, seed=0)
    assert built == ["pid", "pid"]  # once for the flights, once for hover recovery
    assert [r["group"] for r in result.nrmse_rows] == ["position", "velocity", "euler", "angular_velocity", "mean"] * 2
    assert {r["family"] for r in result.scoped_rows["family"]} == {"helix", "multisine"}
    assert {r["case"] for r in result.scoped_rows["case"]} == {"helix/zero", "multisine/constant"}
    assert all(r["n_windows"] == 8 for r in result.nrmse_rows)
    # The zero-heading helix's Euler angles are small: flagged as a small denominator.
    euler = {r["family"]: r for r in result.scoped_rows["family"] if r["group"] == "euler" and r["horizon"] == 20}
    assert euler["helix"]["inflated"] and not euler["multisine"]["inflated"]
    # A constant prediction: its absolute error is the motion over the window, recomputed by hand.
    x_pred, x_true, traj, start = result.predictions[20]
    np.testing.assert_allclose(x_pred, np.broadcast_to(x[traj, start][:, None], x_pred.shape), atol=1e-12)
    assert result.hover_rows[0]["controller"] == "pid" and result.hover_rows[0]["n_trials"] == 3
    assert result.flown["pid"][0][0].shape == (101, 13)


def test_leave_one_family_out_fits_without_the_family_and_scores_it():
    from pipeline.evaluation import leave_one_family_out

    refs = [sample_references(f, 2, np.random.default_rng(i), duration=2.0, dt=DT) for i, f in
            enumerate(["helix", "lemniscate", "helix", "lemniscate"])]
    ref = Reference(refs[0].t, *(np.concatenate([getattr(r, k) for r in refs]) for k in ("x", "acc", "jerk", "u")))
    x, u = simulate(P, GeometricPD(P), ref, DT)
    family = np.array(["helix"] * 2 + ["lemniscate"] * 2 + ["helix"] * 2 + ["lemniscate"] * 2)
    train = np.arange(8) < 4
    lifting = Lifting.from_config([{"name": "const"}, {"name": "x"}])
    seen = []

    def fit(mask):
        seen.append(sorted(set(family[mask])))
        # A model that knows which families it saw: identity plus a family-dependent drift.
        A = np.eye(lifting.dim)
        A[1, 4] = 0.01 * len(seen[-1])  # p_x += 0.01 n v_x
        return A, np.zeros((lifting.dim, 4)), lifting.C, lifting, None

    settings = EvaluationSettings((20,), 2, 20, 1.0, Offsets(0, 0, 0, 0), 1, 1.0, Offsets(0, 0, 0, 0), False,
                                  1.0, 1.0, 100, 0.95, {})
    rows = leave_one_family_out(fit, x, u, family, train, ~train, settings, seed=0)
    assert seen == [["helix", "lemniscate"], ["lemniscate"], ["helix"]]
    assert {r["left_out"] for r in rows} == {"helix", "lemniscate"}
    for r in rows:
        assert r["n_train_flights"] == 2 and r["n_flights"] == 2
        assert r["ratio"] == pytest.approx(r["left_out_mean"] / r["in_distribution_mean"])
    # Different models on the same windows: the position rows differ, the rate rows (untouched) agree.
    pos = next(r for r in rows if r["left_out"] == "helix" and r["group"] == "position")
    rates = next(r for r in rows if r["left_out"] == "helix" and r["group"] == "angular_velocity")
    assert pos["ratio"] != pytest.approx(1.0) and rates["ratio"] == pytest.approx(1.0)


def test_relifted_prediction_restarts_from_its_own_normalised_state(flights):
    """relift_steps = k: each k-step segment is the plain rollout from the previous segment's last
    predicted state (quaternion normalised), lifted in that state's own frame; no recorded state
    after the first is used, and the heading-frame symmetry survives."""
    _, x, u = flights
    lifting = Lifting.from_config(paper_observables() + [{"name": "R"}], dedup=True, frame="heading")
    rng = np.random.default_rng(4)
    p = lifting.dim
    A = np.eye(p) + 0.01 * rng.normal(size=(p, p)) / np.sqrt(p)
    B = 0.01 * rng.normal(size=(p, 4))
    traj, start = np.array([0, 2, 1]), np.array([10, 200, 330])
    once, truth = predict_windows(A, B, lifting.C, lifting, x, u, traj, start, 150)
    for k in (150, 1000):
        np.testing.assert_array_equal(predict_windows(A, B, lifting.C, lifting, x, u, traj, start, 150, k)[0], once)
    relifted, truth_k = predict_windows(A, B, lifting.C, lifting, x, u, traj, start, 150, 40)
    np.testing.assert_array_equal(truth_k, truth)
    np.testing.assert_array_equal(relifted[:, :40], once[:, :40])
    # The second segment by hand: normalise, lift in its own frame, roll, map back.
    x0 = relifted[:, 39].copy()
    x0[:, 6:10] /= np.linalg.norm(x0[:, 6:10], axis=-1, keepdims=True)
    z = lifting(to_frame(x0, x0))
    manual = []
    for j in range(40):
        z = z @ A.T + u[traj, start + 40 + j] @ B.T
        manual.append(from_frame(z @ lifting.C.T, x0))
    np.testing.assert_allclose(relifted[:, 40:80], np.stack(manual, axis=1), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(relifted[:, 40:] - once[:, 40:])) > 1e-6
    # Recorded states after each window's first do not enter the prediction.
    scrambled = x.copy()
    for t, s in zip(traj, start):
        scrambled[t, s + 1:] += 1.0
    np.testing.assert_array_equal(predict_windows(A, B, lifting.C, lifting, scrambled, u, traj, start, 150, 40)[0],
                                  relifted)
    y = rotate_translate(x, 2.1, [-4.0, 1.0, 0.5])
    expected = rotate_translate(relifted, 2.1, [-4.0, 1.0, 0.5])
    pred_y, _ = predict_windows(A, B, lifting.C, lifting, y, u, traj, start, 150, 40)
    np.testing.assert_allclose(pred_y[..., 0:6], expected[..., 0:6], atol=1e-9)
    np.testing.assert_allclose(pred_y[..., 10:13], expected[..., 10:13], atol=1e-9)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_relift_steps_must_be_a_positive_integer(flights, bad):
    _, x, u = flights
    lifting = Lifting.from_config(paper_observables(), dedup=True, frame="heading")
    A, B = np.eye(lifting.dim), np.zeros((lifting.dim, 4))
    with pytest.raises(ConfigError, match="relift_steps"):
        predict_windows(A, B, lifting.C, lifting, x, u, np.array([0]), np.array([0]), 50, bad)


@pytest.mark.parametrize("bad", [0, -1, True])
def test_evaluation_settings_reject_a_bad_relift_steps(bad):
    settings = EvaluationSettings((20,), 2, 20, 1.0, Offsets(0, 0, 0, 0), 1, 1.0, Offsets(0, 0, 0, 0), False,
                                  1.0, 1.0, 100, 0.95, {}, relift_steps=bad)
    with pytest.raises(ConfigError, match="relift_steps"):
        settings.validate(100, DT)
    # The same settings with a valid value pass.
    EvaluationSettings((20,), 2, 20, 1.0, Offsets(0, 0, 0, 0), 1, 1.0, Offsets(0, 0, 0, 0), False,
                       1.0, 1.0, 100, 0.95, {}, relift_steps=7).validate(100, DT)
