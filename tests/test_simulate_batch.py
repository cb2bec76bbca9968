"""One batch for dithered and undithered flights (``simulate(excited=...)``): each flight flies as
it would in a batch of its own kind, with the same dither draws."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.controllers import Excitation, GeometricPD
from pipeline.simulation import simulate
from pipeline.trajectories import Reference
from test_controllers import DT, P, hover_reference


def _subset(ref: Reference, rows: np.ndarray) -> Reference:
    return Reference(ref.t, ref.x[rows], ref.acc[rows], ref.jerk[rows], ref.u[rows])


def test_one_batch_flies_as_two():
    ref = hover_reference(5, 1.0, position=(0.3, -0.2, 1.0))
    x0 = ref.x[:, 0].copy()
    x0[:, 0:3] += np.linspace(-0.2, 0.2, 5)[:, None]  # every flight starts elsewhere
    excited = np.array([True, False, True, True, False])
    exc = Excitation(amplitude=0.05, hold_steps=3)
    xs, us = simulate(P, GeometricPD(P), ref, DT, x0=x0, excitation=exc, rng=np.random.default_rng(7),
                      excited=excited)
    on, off = np.flatnonzero(excited), np.flatnonzero(~excited)
    x_on, u_on = simulate(P, GeometricPD(P), _subset(ref, on), DT, x0=x0[on], excitation=exc,
                          rng=np.random.default_rng(7))
    x_off, u_off = simulate(P, GeometricPD(P), _subset(ref, off), DT, x0=x0[off])
    # Equal up to rounding: numpy's vector loops may round a flight's last bit differently
    # depending on where in the batch it sits.
    np.testing.assert_allclose(xs[on], x_on, rtol=0, atol=1e-12)
    np.testing.assert_allclose(us[on], u_on, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xs[off], x_off, rtol=0, atol=1e-12)
    np.testing.assert_allclose(us[off], u_off, rtol=0, atol=1e-12)
    # The dither moved the excited flights' thrusts (and only theirs) by up to its amplitude.
    pd_only, _ = simulate(P, GeometricPD(P), ref, DT, x0=x0)
    assert np.abs(xs[on] - pd_only[on]).max() > 1e-6
    np.testing.assert_allclose(xs[off], pd_only[off], rtol=0, atol=1e-12)


def test_excited_mask_must_match_the_batch():
    ref = hover_reference(3, 0.1)
    with pytest.raises(ValueError, match=r"excited must have shape \(3,\)"):
        simulate(P, GeometricPD(P), ref, DT, excitation=Excitation(amplitude=0.05, hold_steps=1),
                 rng=np.random.default_rng(0), excited=np.array([True, False]))
