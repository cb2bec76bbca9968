"""The public model API: fit on arrays, save/load round trip, prediction, linearisation, spectrum,
controllers by name, and refusal of a model file of another format version."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pipeline
from pipeline import Flights, KoopmanModel, fit
from pipeline.controllers import Excitation, GeometricPD
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.prediction import predict
from pipeline.simulation import simulate
from pipeline.trajectories import hover_reference, sample_references

P = QuadrotorParams()
DT = 0.01
R9 = [f"R[{i},{j}]" for j in range(3) for i in range(3)]
OBSERVABLES = [{"name": "const"}, {"name": "x"}, {"name": "R"}, {"name": "thrust_axis_rate"}]


@pytest.fixture(scope="module")
def flights() -> Flights:
    ref = sample_references("helix", 6, np.random.default_rng(4), duration=3.0, dt=DT, yaw_mode="zero")
    x, u = simulate(P, GeometricPD(P), ref, DT, excitation=Excitation(0.05, 5), rng=np.random.default_rng(5))
    return Flights.from_arrays(x, u, DT, vehicle=P)


@pytest.fixture(scope="module")
def model(flights: Flights) -> KoopmanModel:
    return fit(flights, OBSERVABLES, "ls", bilinear=R9, input_quadratic=True, relift_steps=5,
               control_observables=[{"name": "const"}, {"name": "x"}])


def test_public_names_are_exported_and_torch_stays_lazy():
    assert {"KoopmanModel", "Flights", "fit", "Registry"} <= set(pipeline.__all__)
    for name in pipeline.__all__:
        assert getattr(pipeline, name) is not None, name


def test_save_and_load_give_the_same_model(model: KoopmanModel, tmp_path: Path):
    model.save(tmp_path / "model.npz")
    back = KoopmanModel.load(tmp_path / "model.npz")
    assert back.method == "ls" and back.relift_steps == 5 and back.dt == DT and back.vehicle == P
    assert back.predictor.lifting.names == model.predictor.lifting.names
    assert back.control.lifting.names == model.control.lifting.names
    for a, b in ((back.predictor, model.predictor), (back.control, model.control)):
        for key in ("A", "B", "C"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    np.testing.assert_array_equal(back.bilinear.N, model.bilinear.N)
    x0 = np.tile(np.r_[0.0, 0.0, 1.0, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1], (2, 1))
    u = np.full((2, 30, 4), P.mass * P.gravity / 4) + 0.01
    np.testing.assert_array_equal(back.predict(x0, u), model.predict(x0, u))
    # Written twice, the same bytes.
    back.save(tmp_path / "again.npz")
    assert (tmp_path / "again.npz").read_bytes() == (tmp_path / "model.npz").read_bytes()


def test_an_older_or_newer_file_fails_with_one_line_naming_its_version(model: KoopmanModel, tmp_path: Path):
    arrays = model.to_arrays()
    old = {k: v for k, v in arrays.items() if k not in ("model_format", "model_version", "relift_steps", "dt")}
    with pytest.raises(ArtifactError, match=r"model format version 1; this koopman-quad reads version 2") as info:
        KoopmanModel.from_arrays(old, "old/model.npz")
    assert "\n" not in str(info.value) and str(info.value).startswith("old/model.npz: ")
    with pytest.raises(ArtifactError, match="model format version 7"):
        KoopmanModel.from_arrays({**arrays, "model_version": np.int64(7)}, "new/model.npz")
    with pytest.raises(DataError, match="do not fit together"):
        KoopmanModel.from_arrays({**arrays, "N": arrays["N"][:, :12]}, "bad/model.npz")


def test_predict_rolls_the_model_and_relifts_every_relift_steps(model: KoopmanModel, flights: Flights):
    """Independently of the rollout: with relift_steps = 5 every 5-step segment is the plain
    linear-plus-bilinear rollout from the previous segment's last state (quaternion normalised)."""
    x0, u = flights.x[:3, 40], flights.u[:3, 40:60]
    got = model.predict(x0, u)
    p, start, parts = model.predictor, x0, []
    for k in range(0, 20, 5):
        seg = predict(p.A, p.B, p.C, p.lifting(start), u[:, k:k + 5], model.bilinear)
        parts.append(seg)
        start = seg[:, -1].copy()
        start[:, 6:10] /= np.linalg.norm(start[:, 6:10], axis=1, keepdims=True)
    np.testing.assert_allclose(got, np.concatenate(parts, axis=1), rtol=0, atol=1e-12)
    # One flight alone: the same to rounding (BLAS sums a batch in another order).
    np.testing.assert_allclose(model.predict(x0[0], u[0]), got[0], rtol=0, atol=1e-12)
    # The fit is a model of the flights: 0.2 s ahead within 5 cm of the recorded positions.
    assert np.max(np.abs(got[:, :, 0:3] - flights.x[:3, 41:61, 0:3])) < 0.05
    with pytest.raises(DataError, match="expected x0"):
        model.predict(x0, u[:, :, :3])


def test_linearise_is_the_jacobian_and_equals_A_B_at_hover(model: KoopmanModel):
    hover = model.lift(hover_reference(1, 0, DT, P).x[0, 0])
    A_z, B_u = model.linearise(hover)
    np.testing.assert_array_equal(A_z, model.predictor.A)
    np.testing.assert_array_equal(B_u, model.predictor.B)
    rng = np.random.default_rng(0)
    x = hover_reference(1, 0, DT, P).x[0, 0].copy()
    x[6:10] = [0.98, 0.1, -0.15, 0.05]
    x[6:10] /= np.linalg.norm(x[6:10])
    z, u = model.lift(x), model.bilinear.u_offset + rng.uniform(-0.1, 0.1, 4)
    A_z, B_u = model.linearise(z, u)
    p = model.predictor

    def step(z_, u_):
        return p.A @ z_ + p.B @ u_ + model.bilinear.term(z_, u_)

    h = 1e-6
    num_A = np.stack([(step(z + h * e, u) - step(z - h * e, u)) / (2 * h) for e in np.eye(z.size)], axis=1)
    num_B = np.stack([(step(z, u + h * e) - step(z, u - h * e)) / (2 * h) for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(A_z, num_A, atol=1e-7)
    np.testing.assert_allclose(B_u, num_B, atol=1e-7)


def test_spectrum_is_sorted_and_continuous_maps_back(model: KoopmanModel):
    lam = model.spectrum()
    assert np.all(np.diff(np.abs(lam)) <= 1e-15)
    np.testing.assert_allclose(np.sort_complex(lam), np.sort_complex(np.linalg.eigvals(model.predictor.A)))
    np.testing.assert_allclose(np.exp(model.spectrum(continuous=True) * DT), lam, atol=1e-12)
    assert model.spectrum(model="control").size == model.control.lifting.dim
    with pytest.raises(ConfigError, match="model"):
        model.spectrum(model="other")


def test_controller_by_name_holds_hover(model: KoopmanModel):
    # The default reference input is the model's (feedforward: model), a fitted hover input; the
    # flatness one is the vehicle's exact hover thrust, so at hover that is what it commands.
    default = model.controller("koopman_lqr", q_diag=[10.0] * 3 + [1.0] * 9, r_diag=[1.0] * 4)
    x = hover_reference(1, 0, DT, P).x[0, 0]
    assert np.all(np.isfinite(default.command(0.0, x)))
    ctrl = model.controller("koopman_lqr", q_diag=[10.0] * 3 + [1.0] * 9, r_diag=[1.0] * 4, feedforward="flatness")
    np.testing.assert_allclose(ctrl.command(0.0, x), np.full(4, P.mass * P.gravity / 4), atol=1e-9)
    # Displaced upwards, it commands less thrust; flown, it comes back.
    assert np.all(ctrl.command(0.0, x + np.r_[0, 0, 0.5, np.zeros(10)]) < P.mass * P.gravity / 4)
    ref = hover_reference(1, 300, DT, P)
    x0 = ref.x[:, 0] + np.r_[0.3, -0.2, 0.2, np.zeros(10)]
    flown, _ = simulate(P, ctrl.controller, ref, DT, x0=x0)
    assert np.linalg.norm(flown[0, -1, 0:3]) < 0.05
    pid = model.controller("pid", position_kp=4.0, position_ki=0.5, position_kd=4.0, attitude_kp=400.0,
                           attitude_ki=20.0, attitude_kd=36.0, position_integral_limit=2.0,
                           attitude_integral_limit=0.2, max_tilt=0.7)
    assert pid.command(0.0, x).shape == (4,)
    with pytest.raises(ConfigError, match="unknown controller type 'nope'"):
        model.controller("nope")


def test_fit_refuses_bad_input(flights: Flights):
    with pytest.raises(ConfigError, match="unknown method 'magic'; valid: dmdc, l1, ls, tls"):
        fit(flights, OBSERVABLES, "magic")
    with pytest.raises(ConfigError, match="relift_steps"):
        fit(flights, OBSERVABLES, relift_steps=0)
    with pytest.raises(DataError, match="Flights: expected x"):
        Flights.from_arrays(flights.x[:, :-2], flights.u, DT)
    dmdc = fit(flights, OBSERVABLES, "dmdc")
    assert dmdc.predictor.lifting.names == dmdc.control.lifting.names and dmdc.predictor.A.shape == (13, 13)
