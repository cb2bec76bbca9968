"""Measurement noise: the statistics it promises, a clean flight underneath, the config checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from pipeline.errors import ConfigError
from pipeline.noise import NOISE_GROUPS, MeasurementNoise, Smoother
from pipeline.rotation import quat_conjugate, quat_multiply

STD = {"position": 0.01, "velocity": 0.02, "attitude": 0.03, "angular_velocity": 0.04}


def states(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` random states with unit quaternions."""
    x = rng.normal(size=(n, 13))
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    return x


def rotation_vector(q: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) of unit quaternions (..., 4), the inverse of axis_angle_to_quat."""
    q = q * np.sign(q[..., :1])  # the short way round
    angle = 2 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), q[..., 0])
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    return q[..., 1:] / np.where(s > 0, s, 1) * angle[..., None]


def test_off_draws_nothing_and_changes_nothing():
    rng = np.random.default_rng(0)
    x = states(50, rng)
    for noise in (MeasurementNoise(0.0, STD), MeasurementNoise(3.0, dict.fromkeys(NOISE_GROUPS, 0.0))):
        gen = np.random.default_rng(1)
        out = noise.apply(x, gen)
        assert np.array_equal(out, x) and out is not x
        assert gen.random() == np.random.default_rng(1).random()  # no draw was made


def test_each_group_has_the_stated_standard_deviation_and_zero_mean():
    level, n = 2.5, 40_000
    x = states(n, np.random.default_rng(2))
    out = MeasurementNoise(level, STD).apply(x, np.random.default_rng(3))
    # Attitude: the body-frame rotation between recorded and true attitude.
    delta = {
        "position": out[:, 0:3] - x[:, 0:3],
        "velocity": out[:, 3:6] - x[:, 3:6],
        "attitude": rotation_vector(quat_multiply(quat_conjugate(x[:, 6:10]), out[:, 6:10])),
        "angular_velocity": out[:, 10:13] - x[:, 10:13],
    }
    for group, d in delta.items():
        sigma = level * STD[group]
        # Sample std of n normal draws: relative standard error 1/sqrt(2n) ~ 0.35 %; allow 5 of them.
        np.testing.assert_allclose(d.std(axis=0), sigma, rtol=5 / np.sqrt(2 * n), err_msg=group)
        np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=5 * sigma / np.sqrt(n), err_msg=group)
    np.testing.assert_allclose(np.linalg.norm(out[:, 6:10], axis=1), 1.0, atol=1e-12)
    assert np.array_equal(out, MeasurementNoise(level, STD).apply(x, np.random.default_rng(3)))


def test_the_stage_records_noisy_training_flights_of_clean_flights(tmp_path):
    """Same seed with and without noise: same commands (the flight is clean), noisy train states
    only, held-out flights untouched."""
    from test_stages import run_stage

    common = ["simulate.duration=1.0"]  # on the tiny mixture of test_stages.TINY
    run_stage("simulate", tmp_path / "clean", *common)
    run_stage("simulate", tmp_path / "noisy", *common, "simulate.measurement_noise.level=2")
    clean, noisy = (np.load(tmp_path / d / "simulate/trajectories.npz") for d in ("clean", "noisy"))
    assert np.array_equal(clean["u"], noisy["u"])
    train = clean["split"] == "train"
    assert np.array_equal(clean["x"][~train], noisy["x"][~train])
    d = noisy["x"][train, :, 0:3] - clean["x"][train, :, 0:3]
    assert 0.5 * 2 * 0.005 < d.std() < 2 * 2 * 0.005  # level 2 x the default 5 mm


@pytest.mark.parametrize("level, std, key", [
    (-1.0, STD, "level"),
    (float("nan"), STD, "level"),
    (1.0, {**STD, "position": -0.1}, "std.position"),
    (1.0, {**STD, "quaternion": 0.1}, "std"),
    (1.0, {k: v for k, v in STD.items() if k != "velocity"}, "std"),
])
def test_bad_values_name_their_key(level, std, key):
    with pytest.raises(ConfigError) as err:
        MeasurementNoise(level, std).validate()
    assert err.value.key == key


def test_smoothing_keeps_polynomials_and_cuts_white_noise():
    """Savitzky-Golay of order 3 reproduces a cubic exactly (also at the edges) and divides white
    noise's variance by about its centre coefficient's inverse; quaternions come out unit."""
    t = np.linspace(0.0, 1.0, 200)
    x = np.zeros((2, t.size, 13))
    x[..., 0] = 1.0 + t - 2.0 * t**2 + 0.5 * t**3
    x[..., 6] = 1.0
    smoother = Smoother("savgol", 21, 3)
    smoother.validate()
    np.testing.assert_allclose(smoother.apply(x)[..., 0], x[..., 0], atol=1e-12)
    rng = np.random.default_rng(0)
    noisy = x.copy()
    noisy[..., 3] = rng.normal(0.0, 1.0, (2, t.size))
    noisy[..., 6:10] += rng.normal(0.0, 0.01, (2, t.size, 4))
    out = smoother.apply(noisy)
    centre = out[:, 20:-20, 3]
    assert centre.var() == pytest.approx(savgol_coeffs(21, 3)[10], rel=0.15)
    np.testing.assert_allclose(np.linalg.norm(out[..., 6:10], axis=-1), 1.0, atol=1e-14)
    assert Smoother().apply(noisy) is noisy


@pytest.mark.parametrize("kw, key", [({"method": "kalman"}, "method"), ({"window": 10}, "window"),
                                     ({"window": 3, "order": 3}, "window"), ({"order": -1}, "order")])
def test_bad_smoothing_names_its_key(kw, key):
    with pytest.raises(ConfigError) as err:
        Smoother(**{"method": "savgol", **kw}).validate()
    assert err.value.key == key
