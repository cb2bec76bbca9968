"""The hover scenarios of a non-ideal world against the PD's analytic steady state: a force F on
a vehicle held by a PD of stiffness k_p = m wn^2 settles F / k_p away from the hover point."""

from __future__ import annotations

import pytest

from pipeline.controllers import GeometricPD
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.world import Wind, World
from pipeline.world_scenarios import ScenarioSettings, disturbances, wind_levels

PARAMS = QuadrotorParams()
SETTINGS = dict(n_trials=3, duration=10.0, score_after=8.0, steady_window=1.0, wind_forces=(0.0, 0.3),
                event_time=1.0, payload_scale=1.2, fault_motor=1, fault_efficiency=0.9, tolerance=0.02,
                recovery_time=3.0)


def _pd():
    return GeometricPD(PARAMS)


def test_the_pd_settles_force_over_stiffness_from_the_wind():
    # Equal drag on every body axis: the drag force is d (w - v) whatever the tilt.
    world = World(name="wind", wind=Wind(direction_deg=None), drag=(0.1, 0.1, 0.1))
    rows = wind_levels(PARAMS, {"pd": _pd}, world, 0.01, ScenarioSettings(**SETTINGS), (0,), None, 200, 0.95)
    k_p = PARAMS.mass * 2.0**2
    calm, windy = rows
    assert calm["steady_offset"] < 1e-9 and calm["n_diverged"] == 0
    assert windy["wind_speed"] == pytest.approx(3.0)
    assert windy["steady_offset"] == pytest.approx(0.3 / k_p, rel=2e-3)
    assert windy["steady_offset_ci_low"] <= windy["steady_offset"] <= windy["steady_offset_ci_high"]


def test_the_pd_sags_by_the_payload_weight_over_stiffness_and_does_not_recover():
    world = World(name="drag", drag=(0.1, 0.1, 0.1))
    rows = {r["event"]: r for r in disturbances(PARAMS, {"pd": _pd}, world, 0.01, ScenarioSettings(**SETTINGS),
                                                (0,), None, 200, 0.95)}
    k_p = PARAMS.mass * 2.0**2
    payload = rows["payload x1.2"]
    assert payload["max_error_after"] == pytest.approx(0.2 * PARAMS.mass * PARAMS.gravity / k_p, rel=5e-3)
    assert payload["n_recovered"] == 0
    assert rows["none"]["n_recovered"] == 3 and rows["none"]["max_error_after"] < 1e-9
    assert "motor 1 at 90%" in rows


@pytest.mark.parametrize("change, key", [({"n_trials": 0}, "n_trials"), ({"event_time": 10.0}, "event_time"),
                                         ({"wind_forces": ()}, "wind_forces"), ({"payload_scale": 0.5}, "payload_scale"),
                                         ({"fault_efficiency": 0.0}, "fault_efficiency")])
def test_bad_settings_name_their_key(change, key):
    with pytest.raises(ConfigError) as err:
        ScenarioSettings(**{**SETTINGS, **change}).validate()
    assert err.value.key == key
