"""Divergence inside the batch: a diverged flight is frozen at once, the others fly on unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.lqr_control import LocalLQR, perturb
from pipeline.simulation import DivergenceLimits, _out_of_bounds, simulate_each
from pipeline.errors import ConfigError
from pipeline.stress import LimitMonitor
from stages.config import register as register_schema
from pipeline.trajectories import hover_reference

P = QuadrotorParams()
DT = 0.01
CONF = Path(__file__).resolve().parent.parent / "conf"
LIMITS = DivergenceLimits(position_error=2.0, tilt=np.radians(90.0), angular_velocity=30.0)


class CountingClimb:
    """The hover LQR, except full thrust (a climb away) for vehicles with p_y > 0.5 m; counts its calls."""

    def __init__(self) -> None:
        self.lqr = LocalLQR(P, DT, 1e3 * np.eye(12), np.eye(4))
        self.calls = 0

    def reset(self, n_vehicles: int) -> None:
        self.lqr.reset(n_vehicles)
        self.calls = 0

    def __call__(self, x, ref):
        self.calls += 1
        u = self.lqr(x, ref)
        u[x[:, 1] > 0.5] = P.thrust_max
        return u


def starts(runaway: list[int], n: int = 5) -> np.ndarray:
    e = np.zeros((n, 12))
    e[:, 0] = np.linspace(0.1, 0.5, n)
    e[runaway, 1] = 1.0
    return perturb(hover_state(), e)


def test_diverged_flight_is_frozen_and_the_others_are_byte_identical():
    ref = hover_reference(5, 600, DT, P)
    ctrl = CountingClimb()
    calm, calm_notes = simulate_each(P, ctrl, ref, DT, x0=starts([]), limits=LIMITS)
    assert calm_notes == [""] * 5 and ctrl.calls == 600
    flown, notes = simulate_each(P, ctrl, ref, DT, x0=starts([1, 3]), limits=LIMITS, partial=True)
    # The batch is flown once: no re-flights of its halves.
    assert ctrl.calls == 600
    for i in (0, 2, 4):
        assert notes[i] == ""
        np.testing.assert_array_equal(flown[i][0], calm[i][0])
        np.testing.assert_array_equal(flown[i][1], calm[i][1])
    for i in (1, 3):
        x, u = flown[i]
        # Climbing at ~g from 1 m off: 2 m off the reference after ~0.5 s.
        assert notes[i].startswith(f"flight {i} diverged at t=0.") and "position error" in notes[i]
        assert u.shape[0] == x.shape[0] - 1 and 30 < x.shape[0] < 100
        # Kept up to the last state within the bounds; the next one broke them.
        k = x.shape[0]
        assert not _out_of_bounds(x[-1:], ref.x[i, k - 1:k], LIMITS).any()
        assert float(notes[i].split("t=")[1].split(" s")[0]) == round(k * DT, 2)
    # Without partial a diverged flight has no record at all.
    flown, _ = simulate_each(P, ctrl, ref, DT, x0=starts([1, 3]), limits=LIMITS)
    assert [f is None for f in flown] == [False, True, False, True, False]


def test_batch_stops_once_every_flight_diverged():
    ref = hover_reference(3, 2000, DT, P)
    ctrl = CountingClimb()
    flown, notes = simulate_each(P, ctrl, ref, DT, x0=starts([0, 1, 2], n=3), limits=LIMITS, partial=True)
    assert all(notes) and max(f[0].shape[0] for f in flown) < 100
    assert ctrl.calls == max(f[0].shape[0] for f in flown)


def test_initial_state_past_the_bounds_diverges_at_time_zero():
    ref = hover_reference(2, 50, DT, P)
    x0 = np.stack([hover_state(), hover_state((3.0, 0.0, 0.0))])
    flown, notes = simulate_each(P, CountingClimb(), ref, DT, x0=x0, limits=LIMITS, partial=True)
    assert notes[0] == "" and notes[1] == "flight 1 diverged at t=0.00 s: position error 3 m > 2 m"
    assert flown[1][0].shape == (0, 13) and flown[1][1].shape == (0, 4)


def test_limit_monitor_counts_only_the_flights_still_flying():
    ref = hover_reference(5, 600, DT, P)
    monitor = LimitMonitor(CountingClimb(), P)
    flown, notes = simulate_each(P, monitor, ref, DT, x0=starts([1, 3]), limits=LIMITS, partial=True)
    # One call per step while a flight flies: up to the step that broke the bounds.
    assert monitor.commands == 4 * (3 * 600 + flown[1][0].shape[0] + flown[3][0].shape[0])
    # The climbers' full-thrust commands count, their frozen steps after the divergence do not.
    assert monitor.saturated >= 4 * (flown[1][0].shape[0] + flown[3][0].shape[0]) - 8


def composed(*overrides: str):
    register_schema()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def test_the_divergence_group_is_the_documented_default():
    limits = DivergenceLimits.from_config(OmegaConf.to_container(composed().divergence))
    assert limits == DivergenceLimits(10.0, np.radians(90.0), 30.0)


@pytest.mark.parametrize(("override", "key"), [
    ("divergence.tilt_deg=0", "divergence.tilt_deg"), ("divergence.tilt_deg=200", "divergence.tilt_deg"),
    ("divergence.position_error=-1", "divergence.position_error"),
    ("divergence.angular_velocity=nan", "divergence.angular_velocity"),
])
def test_a_bad_divergence_bound_is_refused_by_the_stages_that_use_it(override, key):
    from stages import evaluate, stress

    cfg = composed(override)
    for stage in (evaluate, stress):
        with pytest.raises(ConfigError) as info:
            stage.configure(cfg)
        assert info.value.key == key and "\n" not in str(info.value)
