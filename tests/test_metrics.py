"""Metrics against hand-computed values, the paper's Table II and independent rotations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.errors import DataError
from pipeline.metrics import (MEAN_ROW, nrmse, nrmse_by_group, rms_error_by_group, state_groups,
                              summarise, wrap_angle)
from pipeline.rotation import euler_to_quat
from pipeline.state import STATE_GROUPS

# Table II of the paper: group -> (mean, std) of the NRMSE in percent.
PAPER_TABLE = {
    "position": (3.2529, 2.3216),
    "velocity": (4.8129, 3.8608),
    "euler": (2.4398, 2.4263),
    "angular_velocity": (7.8525, 6.6367),
}


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Quaternions of pure yaw rotations about the world z axis, written out."""
    yaw = np.asarray(yaw, dtype=np.float64)
    z = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], axis=-1)


def states(p=(0, 0, 0), v=(0, 0, 0), q=(1, 0, 0, 0), w=(0, 0, 0)) -> np.ndarray:
    return np.concatenate([p, v, q, w]).astype(np.float64)


def test_nrmse_hand_computed():
    assert nrmse([3.0, 5.0], [3.0, 4.0]) == pytest.approx(20.0, rel=1e-15)
    pred = np.array([[3.0, 5.0], [0.0, 2.0]])
    true = np.array([[3.0, 4.0], [0.0, 1.0]])
    np.testing.assert_allclose(nrmse(pred, true, axis=-1), [20.0, 100.0], rtol=1e-15)
    # All axes: ||(0,1,0,1)|| / ||(3,4,0,1)|| = sqrt(2) / sqrt(26).
    assert nrmse(pred, true) == pytest.approx(100 * np.sqrt(2 / 26), rel=1e-14)
    np.testing.assert_allclose(nrmse(pred, true, axis=0), [0.0, 100 * np.sqrt(2 / 17)],
                               rtol=1e-14)


def test_nrmse_zero_truth_is_nan_and_divergence_is_inf():
    out = nrmse(np.array([[1.0, 0.0], [0.0, 0.0], [2.0, 2.0]]),
                np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]), axis=1)
    assert np.isnan(out[0]) and np.isnan(out[1]) and out[2] == pytest.approx(100.0)
    assert nrmse([np.inf], [1.0]) == np.inf
    with pytest.raises(DataError, match="shapes differ"):
        nrmse([1.0, 2.0], [1.0])


def test_nrmse_by_group_hand_computed_with_wrapped_yaw():
    # One window of two steps; every group gets a hand-computable error.
    true = np.stack([
        states(p=(1, 0, 0), v=(0, 0, 1), q=yaw_quat(3.1), w=(1, 2, 2)),
        states(p=(0, 2, 0), v=(0, 0, 1), q=yaw_quat(-3.1), w=(1, 2, 2)),
    ])
    pred = np.stack([
        states(p=(1, 0, 0), v=(0, 0, 1), q=yaw_quat(3.1), w=(1, 2, 2)),
        states(p=(0, 2, 1), v=(0, 0, 2), q=yaw_quat(3.1), w=(1, 2, 3)),
    ])
    out = nrmse_by_group(pred[None], true[None])
    assert list(out) == list(STATE_GROUPS)
    assert all(v.shape == (1,) for v in out.values())
    assert out["position"][0] == pytest.approx(100 / np.sqrt(5), rel=1e-13)
    assert out["velocity"][0] == pytest.approx(100 / np.sqrt(2), rel=1e-13)
    assert out["angular_velocity"][0] == pytest.approx(100 / np.sqrt(18), rel=1e-13)
    # Yaw error at step 2 is 3.1 - (-3.1) = 6.2 rad, wrapped to 6.2 - 2 pi; the true yaw
    # is unwrapped along the window to 2 pi - 3.1 at step 2.
    expected = 100 * (2 * np.pi - 6.2) / np.sqrt(3.1**2 + (2 * np.pi - 3.1) ** 2)
    assert out["euler"][0] == pytest.approx(expected, rel=1e-9)


def test_nrmse_by_group_is_per_window():
    rng = np.random.default_rng(0)
    true = np.zeros((3, 4, 13))
    true[..., 0:6] = rng.normal(size=(3, 4, 6))
    true[..., 6:10] = yaw_quat(rng.uniform(-3, 3, size=(3, 4)))
    true[..., 10:13] = rng.normal(size=(3, 4, 3))
    pred = true.copy()
    pred[1, :, 0] += 1.0
    out = nrmse_by_group(pred, true)
    expected = 100 * 2.0 / np.linalg.norm(true[1, :, 0:3])
    np.testing.assert_allclose(out["position"], [0.0, expected, 0.0], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(out["euler"], 0.0, atol=1e-12)
    with pytest.raises(DataError, match=r"\(W, H, 13\)"):
        nrmse_by_group(pred[0], true[0])
    with pytest.raises(DataError, match="shapes differ"):
        nrmse_by_group(pred[:2], true)
    bad = true.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(DataError, match="true states contain NaN"):
        nrmse_by_group(pred, bad)


def test_summary_mean_row_reproduces_the_paper():
    # Two windows m - s and m + s have mean m and population std s exactly.
    windows = {g: np.array([m - s, m + s]) for g, (m, s) in PAPER_TABLE.items()}
    rows = summarise(windows)
    assert [r["group"] for r in rows] == [*PAPER_TABLE, MEAN_ROW]
    for row in rows[:-1]:
        m, s = PAPER_TABLE[row["group"]]
        assert (row["mean"], row["std"], row["n_windows"]) == (pytest.approx(m, abs=1e-12),
                                                               pytest.approx(s, abs=1e-12), 2)
    assert rows[-1]["mean"] == pytest.approx(4.5895, abs=5e-5)
    assert rows[-1]["std"] == pytest.approx(3.8114, abs=5e-5)
    assert rows[-1]["n_windows"] == 8
    # The paper's rule is not the pooled statistics of all windows.
    pooled = np.concatenate(list(windows.values()))
    assert abs(np.std(pooled) - 3.8114) > 0.1
    assert summarise({"a": [1.0, 3.0]}, ddof=1)[0]["std"] == pytest.approx(np.sqrt(2.0))


def test_summarise_rejects_undefined_values():
    with pytest.raises(DataError, match=r"group 'euler' is NaN .* in windows \[1, 3\]"):
        summarise({"position": [1.0, 2.0, 3.0, 4.0], "euler": [1.0, np.nan, 2.0, np.nan]})
    with pytest.raises(DataError, match="no groups"):
        summarise({})
    with pytest.raises(DataError, match="has 1 windows, needs > 1"):
        summarise({"position": [1.0]}, ddof=1)


def test_euler_groups_match_independent_rotations():
    rng = np.random.default_rng(1)
    angles = np.column_stack([rng.uniform(-np.pi, np.pi, 50), rng.uniform(-1.5, 1.5, 50),
                              rng.uniform(-np.pi, np.pi, 50)])
    # Extrinsic x-y-z (= intrinsic Z-Y-X) in scipy is R = Rz(yaw) Ry(pitch) Rx(roll).
    q = Rotation.from_euler("xyz", angles).as_quat(scalar_first=True)
    x = np.zeros((50, 13))
    x[:, 0:6] = rng.normal(size=(50, 6))
    x[:, 6:10] = q * np.where(rng.random((50, 1)) < 0.5, -1.0, 1.0)  # q and -q: one attitude
    x[:, 10:13] = rng.normal(size=(50, 3))
    g = state_groups(x)
    assert list(g) == list(STATE_GROUPS)
    np.testing.assert_allclose(g["euler"], angles, atol=1e-12)
    np.testing.assert_array_equal(g["position"], x[:, 0:3])
    np.testing.assert_array_equal(g["velocity"], x[:, 3:6])
    np.testing.assert_array_equal(g["angular_velocity"], x[:, 10:13])
    np.testing.assert_allclose(state_groups(np.concatenate(
        [x[:, :6], euler_to_quat(angles), x[:, 10:]], axis=1))["euler"], angles, atol=1e-12)
    # Known single-axis rotations, quaternions written out.
    for axis, k in (((1, 0, 0), 0), ((0, 1, 0), 1), ((0, 0, 1), 2)):
        a = 0.4
        quat = np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * np.array(axis)])
        expected = np.zeros(3)
        expected[k] = a
        np.testing.assert_allclose(state_groups(states(q=quat))["euler"], expected, atol=1e-15)


def test_yaw_unwrapping_along_time():
    t = np.arange(40)
    ramps = np.stack([2.9 + 0.05 * t, -2.9 - 0.07 * t])  # crossing +pi and -pi
    x = np.zeros((2, 40, 13))
    x[..., 6:10] = yaw_quat(ramps)
    wrapped = state_groups(x)["euler"][..., 2]
    assert np.max(np.abs(np.diff(wrapped, axis=-1))) > 6.0
    np.testing.assert_allclose(state_groups(x, unwrap_yaw=True)["euler"][..., 2], ramps,
                               atol=1e-12)
    with pytest.raises(DataError, match=r"\(\.\.\., T, 13\)"):
        state_groups(np.zeros(13), unwrap_yaw=True)


def test_rms_error_by_group_hand_computed():
    ref = np.stack([states(q=yaw_quat(np.pi - 0.01), w=(0.5, 0, 0))] * 4)
    x = ref.copy()
    x[:, 0] += 1.0
    x[:, 6:10] = yaw_quat(-np.pi + 0.01)
    x[:2, 10] += 2.0
    out = rms_error_by_group(x, ref)
    assert out["position"] == pytest.approx(np.sqrt(1 / 3), rel=1e-14)
    assert out["velocity"] == 0.0
    assert out["euler"] == pytest.approx(0.02 / np.sqrt(3), rel=1e-9)
    # omega_x off by 2 on 2 of 4 steps: mean square = 2 * 4 / 12.
    assert out["angular_velocity"] == pytest.approx(np.sqrt(8 / 12), rel=1e-14)
    batched = rms_error_by_group(np.stack([x, ref]), np.stack([ref, ref]))
    np.testing.assert_allclose(batched["position"], [np.sqrt(1 / 3), 0.0], rtol=1e-14)
    with pytest.raises(DataError, match="shapes differ"):
        rms_error_by_group(x, ref[:3])


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle([0.0, np.pi / 2, 3 * np.pi / 2, -3 * np.pi / 2, 7.0]),
                               [0.0, np.pi / 2, -np.pi / 2, np.pi / 2, 7.0 - 2 * np.pi],
                               atol=1e-15)
    assert wrap_angle(np.pi) == pytest.approx(-np.pi)


def test_nrmse_by_horizon_matches_windows_cut_to_each_length():
    from pipeline.metrics import nrmse_by_group, nrmse_by_horizon
    from pipeline.rotation import euler_to_quat

    rng = np.random.default_rng(7)
    w, h = 4, 9
    x_true = rng.normal(size=(w, h, 13))
    x_true[..., 6:10] = euler_to_quat(rng.uniform(-3, 3, size=(w, h, 3)))
    x_pred = x_true + 0.1 * rng.normal(size=(w, h, 13))
    x_pred[..., 6:10] = euler_to_quat(rng.uniform(-3, 3, size=(w, h, 3)))
    curve = nrmse_by_horizon(x_pred, x_true)
    for length in (1, 4, h):
        cut = nrmse_by_group(x_pred[:, :length], x_true[:, :length])
        for name, values in cut.items():
            np.testing.assert_allclose(curve[name][:, length - 1], values, rtol=1e-12)


def test_error_by_group_is_what_the_tracking_rms_averages():
    from pipeline.metrics import error_by_group, rms_error_by_group

    rng = np.random.default_rng(7)
    x, x_ref = rng.standard_normal((3, 50, 13)), rng.standard_normal((3, 50, 13))
    per_step = error_by_group(x, x_ref)
    for group, rms in rms_error_by_group(x, x_ref).items():
        assert per_step[group].shape == (3, 50)
        np.testing.assert_allclose(np.sqrt(np.mean(per_step[group] ** 2, axis=-1)), rms, rtol=1e-12)
    # A pure position offset of (3, 4, 0) m: 5 m / sqrt(3) at every step, no other group moves.
    y = x_ref.copy()
    y[..., 0:3] += [3.0, 4.0, 0.0]
    offset = error_by_group(y, x_ref)
    np.testing.assert_allclose(offset["position"], 5.0 / np.sqrt(3.0))
    assert all(np.all(offset[g] == 0) for g in ("velocity", "euler", "angular_velocity"))
