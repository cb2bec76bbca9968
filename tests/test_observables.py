"""Lifting (observables) against direct formulas, kinematics and finite differences."""

from __future__ import annotations

import itertools
import json
import math
import warnings

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.observables import OBSERVABLE_FAMILIES, Lifting, paper_observables
from pipeline.state import STATE_NAMES

ALL_FAMILIES = [
    {"name": "const"}, {"name": "x"}, {"name": "p"}, {"name": "pdot"}, {"name": "sin_p"},
    {"name": "cos_p"}, {"name": "R"}, {"name": "R_omega"},
    {"name": "poly", "coords": ["v_y", "p_x", "omega_z"], "degree": 3},
    {"name": "rbf", "coords": ["p_x", "p_y", "q_x"], "n_centres": 4, "shape": 1.5},
    {"name": "rbf", "coords": ["v_z", "omega_x"], "n_centres": 3, "kernel": "thin_plate",
     "shape": 0.7},
]


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vec(m: np.ndarray) -> np.ndarray:
    """Column stacking, written out."""
    return np.concatenate([m[:, 0], m[:, 1], m[:, 2]])


def random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """States with attitudes from random axis-angle pairs, and their Rodrigues matrices."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(-np.pi, np.pi, n)
    x = np.empty((n, 13))
    x[:, 0:6] = rng.normal(scale=2.0, size=(n, 6))
    x[:, 6] = np.cos(angle / 2)
    x[:, 7:10] = np.sin(angle / 2)[:, None] * axis
    x[:, 10:13] = rng.normal(size=(n, 3))
    rots = np.empty((n, 3, 3))
    for k in range(n):
        kk = skew(axis[k])
        rots[k] = np.eye(3) + np.sin(angle[k]) * kk + (1 - np.cos(angle[k])) * kk @ kk
    return x, rots


def column(lifting: Lifting, z: np.ndarray, name: str) -> np.ndarray:
    return z[..., lifting.names.index(name)]


def test_paper_set_layout_and_names():
    lifting = Lifting.from_config(paper_observables())
    assert lifting.dim == 35 == len(set(lifting.names))
    assert lifting.names[:14] == ["1", *STATE_NAMES]
    assert lifting.names[14:20] == ["p_x#2", "p_y#2", "p_z#2", "v_x#2", "v_y#2", "v_z#2"]
    assert lifting.names[20:26] == ["sin(p_x)", "sin(p_y)", "sin(p_z)",
                                    "cos(p_x)", "cos(p_y)", "cos(p_z)"]
    # Column-stacked: rows run fastest.
    assert lifting.names[26:29] == ["R_omega[0,0]", "R_omega[1,0]", "R_omega[2,0]"]
    assert lifting.names[-1] == "R_omega[2,2]"
    assert lifting.constant_column == 0
    assert Lifting.from_config([{"name": "x"}]).constant_column is None


def test_fixed_families_match_direct_formulas():
    rng = np.random.default_rng(1)
    x, rots = random_states(rng, 20)
    lifting = Lifting.from_config([{"name": n} for n in
                                   ("const", "x", "p", "pdot", "sin_p", "cos_p", "R", "R_omega")])
    z = lifting(x)
    assert z.dtype == np.float64 and z.shape == (20, 1 + 13 + 3 + 3 + 3 + 3 + 9 + 9)
    np.testing.assert_array_equal(column(lifting, z, "1"), 1.0)
    np.testing.assert_array_equal(z[:, 1:14], x)
    for k, axis in enumerate("xyz"):
        np.testing.assert_array_equal(column(lifting, z, f"p_{axis}#2"), x[:, k])
        np.testing.assert_array_equal(column(lifting, z, f"v_{axis}#2"), x[:, 3 + k])
        np.testing.assert_allclose(column(lifting, z, f"sin(p_{axis})"), np.sin(x[:, k]))
        np.testing.assert_allclose(column(lifting, z, f"cos(p_{axis})"), np.cos(x[:, k]))
    r_cols = [lifting.names.index(f"R[{i},{j}]") for j in range(3) for i in range(3)]
    w_cols = [lifting.names.index(f"R_omega[{i},{j}]") for j in range(3) for i in range(3)]
    for k in range(20):
        rw = rots[k] @ skew(x[k, 10:13])
        np.testing.assert_allclose(z[k, r_cols], vec(rots[k]), atol=1e-14)
        np.testing.assert_allclose(z[k, w_cols], vec(rw), atol=1e-13)
        for i, j in itertools.product(range(3), range(3)):
            assert z[k, lifting.names.index(f"R_omega[{i},{j}]")] == pytest.approx(
                rw[i, j], abs=1e-13)


def spinning_state(rng: np.random.Generator, r0: np.ndarray, omega: np.ndarray, t: float) -> np.ndarray:
    """A state of a body spinning at constant body rate omega, R(t) = R0 expm(t hat(omega)), at time
    t (quaternion from scipy, a second implementation), with a random position and velocity."""
    x = np.zeros(13)
    x[:6] = rng.normal(size=6)
    x[6:10] = Rotation.from_matrix(r0 @ expm(t * skew(omega))).as_quat(scalar_first=True)
    x[10:13] = omega
    return x


def test_r_omega_is_the_time_derivative_of_r_along_a_rotating_body():
    # A body spinning at constant body rate omega: R(t) = R0 expm(t hat(omega)); the quaternions
    # come from scipy, a second implementation.
    rng = np.random.default_rng(2)
    r0 = Rotation.random(random_state=3).as_matrix()
    omega = np.array([0.8, -1.3, 2.1])
    lifting = Lifting.from_config([{"name": "x"}, {"name": "R"}, {"name": "R_omega"}])
    r_cols = [lifting.names.index(f"R[{i},{j}]") for j in range(3) for i in range(3)]
    w_cols = [lifting.names.index(f"R_omega[{i},{j}]") for j in range(3) for i in range(3)]
    h = 1e-4

    for t in (0.0, 0.37, 1.9):
        z_minus, z_0, z_plus = lifting(np.stack([spinning_state(rng, r0, omega, t + d) for d in (-h, 0.0, h)]))
        np.testing.assert_allclose(z_0[r_cols], vec(r0 @ expm(t * skew(omega))), atol=1e-12)
        d_r = (z_plus[r_cols] - z_minus[r_cols]) / (2 * h)
        np.testing.assert_allclose(z_0[w_cols], d_r, atol=1e-7)


def test_thrust_axis_rates_are_the_derivatives_of_the_thrust_axis_along_a_rotating_body():
    """At constant body rate, d/dt (R e3) = R hat(omega) e3 and d^2/dt^2 (R e3) = R hat(omega)^2 e3
    (the omega_dot part vanishes): central differences of R(t) = R0 expm(t hat(omega)) from scipy."""
    rng = np.random.default_rng(4)
    r0 = Rotation.random(random_state=5).as_matrix()
    omega = np.array([-0.6, 1.1, 1.7])
    lifting = Lifting.from_config([{"name": "x"}, {"name": "R"}, {"name": "thrust_axis_rate"},
                                   {"name": "thrust_axis_rate2"}, {"name": "R_omega"}], dedup=True)
    axis = [lifting.names.index(f"R[{i},2]") for i in range(3)]
    rate = [lifting.names.index(f"R_omega[{i},2]") for i in range(3)]
    rate2 = [lifting.names.index(f"R_omega2[{i},2]") for i in range(3)]
    # The same functions as R_omega's third column, so dedup keeps one of each.
    assert lifting.dim == 13 + 9 + 3 + 3 + 6
    h = 1e-3

    for t in (0.0, 0.8, 2.3):
        z_minus, z_0, z_plus = lifting(np.stack([spinning_state(rng, r0, omega, t + d) for d in (-h, 0.0, h)]))
        np.testing.assert_allclose(z_0[rate], (z_plus[axis] - z_minus[axis]) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(z_0[rate2], (z_plus[axis] - 2 * z_0[axis] + z_minus[axis]) / h ** 2,
                                   atol=1e-5)
        assert np.linalg.norm(z_0[rate2]) > 0.5  # not trivially zero


def test_poly_monomials():
    rng = np.random.default_rng(4)
    x, _ = random_states(rng, 5)
    lifting = Lifting.from_config([{"name": "x"},
                                   {"name": "poly", "coords": ["v_y", "p_x"], "degree": 3}])
    px, vy = x[:, 0], x[:, 4]
    expected = {"p_x^2": px**2, "p_x*v_y": px * vy, "v_y^2": vy**2, "p_x^3": px**3,
                "p_x^2*v_y": px**2 * vy, "p_x*v_y^2": px * vy**2, "v_y^3": vy**3}
    assert lifting.names[13:] == list(expected)
    z = lifting(x)
    for name, value in expected.items():
        np.testing.assert_allclose(column(lifting, z, name), value, rtol=1e-14)
    # Monomials of 3 coordinates, degrees 2..4: C(3+4, 4) minus the constant and linear ones.
    big = Lifting.from_config([{"name": "x"},
                               {"name": "poly", "coords": ["p_x", "p_y", "p_z"], "degree": 4}])
    assert big.dim == 13 + math.comb(7, 4) - 1 - 3


def test_rbf_values_and_centres():
    rng = np.random.default_rng(5)
    x_train, _ = random_states(rng, 200)
    x, _ = random_states(rng, 7)
    lifting = Lifting.from_config([
        {"name": "x"},
        {"name": "rbf", "coords": ["p_y", "p_x"], "n_centres": 5, "shape": 0.8},
        {"name": "rbf", "coords": ["v_z"], "n_centres": 3, "kernel": "thin_plate", "shape": 2.0},
    ], seed=11).fit(x_train)
    assert lifting.names[13:] == [f"rbf{k}(p_x,p_y)" for k in range(5)] + \
        [f"rbf{k}(v_z)" for k in range(5, 8)]
    doc = json.loads(lifting.to_json())["observables"]
    gauss_c, tps_c = np.array(doc[1]["centres"]), np.array(doc[2]["centres"])
    # Centres are distinct training states, restricted to the chosen coordinates.
    train_rows = {tuple(r) for r in x_train[:, [0, 1]]}
    assert all(tuple(c) in train_rows for c in gauss_c) and len({tuple(c) for c in gauss_c}) == 5
    assert set(tps_c[:, 0]) <= set(x_train[:, 5])
    z = lifting(x)
    for k in range(5):
        r2 = np.sum((x[:, [0, 1]] - gauss_c[k]) ** 2, axis=1)
        np.testing.assert_allclose(z[:, 13 + k], np.exp(-r2 / (2 * 0.8**2)), rtol=1e-13)
    for k in range(3):
        rho = np.abs(x[:, 5] - tps_c[k, 0]) / 2.0
        np.testing.assert_allclose(z[:, 18 + k], rho**2 * np.log(rho), rtol=1e-12)
    # At a centre the thin-plate spline takes its limit 0, without a log(0) warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        z_train = lifting(x_train)
    for k in range(3):
        row = np.flatnonzero(x_train[:, 5] == tps_c[k, 0])[0]
        assert z_train[row, 18 + k] == 0.0


def test_rbf_centres_are_seeded_and_reproducible():
    rng = np.random.default_rng(6)
    x_train, _ = random_states(rng, 100)
    cfg = [{"name": "x"}, {"name": "rbf", "coords": ["p_x", "p_y"], "n_centres": 6},
           {"name": "rbf", "coords": ["p_x", "p_y"], "n_centres": 6}]

    def centres(lifting: Lifting) -> list[np.ndarray]:
        return [np.array(e["centres"]) for e in json.loads(lifting.to_json())["observables"][1:]]

    a = centres(Lifting.from_config(cfg, seed=3).fit(x_train))
    b = centres(Lifting.from_config(cfg, seed=3).fit(x_train))
    c = centres(Lifting.from_config(cfg, seed=4).fit(x_train))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[0], a[1])  # each entry draws its own stream
    refit = Lifting.from_config(cfg, seed=3).fit(x_train).fit(x_train)
    np.testing.assert_array_equal(centres(refit)[0], a[0])


def test_json_round_trip_lifts_identically():
    rng = np.random.default_rng(7)
    x_train, _ = random_states(rng, 300)
    x, _ = random_states(rng, 50)
    for dedup in (False, True):
        lifting = Lifting.from_config(ALL_FAMILIES, dedup=dedup, seed=9).fit(x_train)
        text = lifting.to_json()
        back = Lifting.from_json(text)
        assert back.names == lifting.names and back.dedup == dedup and back.is_fitted
        np.testing.assert_array_equal(back(x), lifting(x))
        np.testing.assert_array_equal(back.C, lifting.C)
        assert back.to_json() == text
    unfitted = Lifting.from_json(Lifting.from_config(ALL_FAMILIES).to_json())
    assert not unfitted.is_fitted
    with pytest.raises(RuntimeError, match="fit"):
        unfitted(x)


def test_batched_lifting_matches_rowwise():
    rng = np.random.default_rng(8)
    x_train, _ = random_states(rng, 50)
    x, _ = random_states(rng, 6)
    lifting = Lifting.from_config(ALL_FAMILIES).fit(x_train)
    z = lifting(x.reshape(2, 3, 13))
    assert z.shape == (2, 3, lifting.dim)
    np.testing.assert_allclose(z.reshape(6, -1), np.stack([lifting(r) for r in x]), rtol=1e-15)


def test_c_recovers_the_state():
    rng = np.random.default_rng(12)
    x_train, x = random_states(rng, 40)[0], random_states(rng, 10)[0]
    for cfg in (paper_observables(), ALL_FAMILIES,
                [{"name": "pdot"}, {"name": "p"}, {"name": "const"}, {"name": "x"}]):
        for dedup in (False, True):
            lifting = Lifting.from_config(cfg, dedup=dedup).fit(x_train)
            z = lifting(x)
            assert lifting.C.shape == (13, lifting.dim)
            np.testing.assert_array_equal(z @ lifting.C.T, x)
            np.testing.assert_array_equal(z[:, lifting.state_columns], x)
    # The first occurrence is chosen: here position comes from the p family at the front.
    lifting = Lifting.from_config([{"name": "p"}, {"name": "x"}])
    assert list(lifting.state_columns[:3]) == [0, 1, 2]
    assert list(lifting.state_columns[3:]) == list(range(6, 16))


def test_dedup_drops_exactly_the_repeated_p_and_pdot():
    rng = np.random.default_rng(13)
    x, _ = random_states(rng, 8)
    full = Lifting.from_config(paper_observables())
    dedup = Lifting.from_config(paper_observables(), dedup=True)
    assert (full.dim, dedup.dim) == (35, 29)
    dropped = [n for n in full.names if n not in dedup.names]
    assert dropped == ["p_x#2", "p_y#2", "p_z#2", "v_x#2", "v_y#2", "v_z#2"]
    keep = [full.names.index(n) for n in dedup.names]
    np.testing.assert_array_equal(dedup(x), full(x)[:, keep])
    # Identical functions from different families share a name and are deduplicated too.
    both = Lifting.from_config([{"name": "x"}, {"name": "poly", "coords": ["p_x"]},
                                {"name": "poly", "coords": ["p_x", "v_x"]}], dedup=True)
    assert both.names[13:] == ["p_x^2", "p_x*v_x", "v_x^2"]


@pytest.mark.parametrize(("entries", "key", "pattern"), [
    ([{"name": "x"}, {"name": "foo"}], "observables",
     "unknown observable 'foo'; valid: " + ", ".join(OBSERVABLE_FAMILIES.names())),
    ([{"name": "x"}, {"name": "poly", "coords": ["p_x", "p_w"]}], "observables.1.coords",
     "unknown state coordinate 'p_w'; valid: " + ", ".join(STATE_NAMES)),
    ([{"name": "x"}, {"name": "rbf", "coords": ["yaw"], "n_centres": 2}], "observables.1.coords",
     "unknown state coordinate 'yaw'; valid: p_x, p_y"),
    ([{"name": "x"}, {"name": "poly", "coords": ["p_x"], "degree": 1}], "observables.1.degree",
     "must be >= 2, got 1"),
    ([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_centres": 0}],
     "observables.1.n_centres", "must be >= 1, got 0"),
    ([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_centres": 2, "shape": 0.0}],
     "observables.1.shape", "must be > 0, got 0.0"),
    ([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_centres": 2, "shape": -1}],
     "observables.1.shape", "must be > 0, got -1"),
    ([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_centres": 2, "kernel": "cubic"}],
     "observables.1.kernel", "must be one of gaussian, thin_plate, got 'cubic'"),
    ([{"name": "x"}, {"name": "rbf", "coords": ["p_x"], "n_center": 2}],
     "observables.1.n_center", "unknown parameter of 'rbf'; valid: coords, n_centres"),
    ([{"name": "x"}, {"name": "poly"}], "observables.1.coords", "is required by 'poly'"),
    ([{"name": "x"}, {"name": "poly", "coords": "p_x"}], "observables.1.coords",
     "must be a non-empty list"),
    ([{"name": "x", "degree": 2}], "observables.0.degree", "unknown parameter of 'x'"),
    ([], "observables", "must be a non-empty list"),
    ([{"name": "p"}, {"name": "pdot"}, {"name": "R_omega"}], "observables",
     "must include the state x .* so that x = C z; missing: q_w, q_x, q_y, q_z, omega_x, "
     "omega_y, omega_z"),
])
def test_config_errors_name_key_and_valid_values(entries, key, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        Lifting.from_config(entries)
    assert info.value.key == key


def test_valid_family_list_is_complete():
    assert OBSERVABLE_FAMILIES.names() == ("R", "R_omega", "const", "cos_p", "p", "pdot", "poly", "rbf",
                                   "sin_p", "thrust_axis_rate", "thrust_axis_rate2", "x")


def test_data_and_artifact_errors():
    lifting = Lifting.from_config([{"name": "x"},
                                   {"name": "rbf", "coords": ["p_x"], "n_centres": 5}])
    with pytest.raises(DataError, match="n_centres=5 exceeds the 3 training states"):
        lifting.fit(np.zeros((3, 13)))
    with pytest.raises(DataError, match=r"\(M, 13\)"):
        lifting.fit(np.zeros(13))
    with pytest.raises(DataError, match="NaN"):
        lifting.fit(np.full((10, 13), np.nan))
    with pytest.raises(RuntimeError, match="fit"):
        lifting(np.zeros(13))
    with pytest.raises(DataError, match=r"\(\.\.\., 13\), got \(4, 12\)"):
        Lifting.from_config([{"name": "x"}])(np.zeros((4, 12)))
    with pytest.raises(ArtifactError, match="lift.json: not valid JSON"):
        Lifting.from_json("{", source="lift.json")
    doc = json.loads(lifting.fit(np.arange(130.0).reshape(10, 13)).to_json())
    doc["observables"][1]["centres"] = [[0.0, 1.0]]
    with pytest.raises(ArtifactError, match=r"observables.1.centres: expected finite \(5, 1\)"):
        Lifting.from_json(json.dumps(doc))
    doc["observables"][1] = {"name": "rbf", "coords": ["p_x"], "n_centres": -1}
    with pytest.raises(ArtifactError, match="n_centres: must be >= 1"):
        Lifting.from_json(json.dumps(doc))
    doc["version"] = 99
    with pytest.raises(ArtifactError, match="unsupported lifting version 99"):
        Lifting.from_json(json.dumps(doc))
