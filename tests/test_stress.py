"""Stress setting: saturation counting, and the stress stage end to end on a tiny tree."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.controllers import CascadedPID
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.simulation import simulate
from pipeline.stress import LimitMonitor
from pipeline.trajectories import hover_reference

REPO = Path(__file__).resolve().parent.parent
PARAMS = QuadrotorParams()


class _Bang:
    """Motor 0 at its maximum, motor 1 at zero, the others at hover."""

    def reset(self, n: int) -> None:
        pass

    def __call__(self, x, ref):
        u = np.full((x.shape[0], 4), PARAMS.hover_thrust)
        u[:, 0], u[:, 1] = PARAMS.thrust_max, PARAMS.motor_thrust_min
        return u


def test_limit_monitor_counts_commands_on_a_limit():
    monitor = LimitMonitor(_Bang(), PARAMS)
    simulate(PARAMS, monitor, hover_reference(3, 5, 0.01, PARAMS), 0.01)
    assert monitor.commands == 3 * 5 * 4
    assert monitor.saturated_share == pytest.approx(0.5)
    hovering = LimitMonitor(CascadedPID(PARAMS, 0.01), PARAMS)
    simulate(PARAMS, hovering, hover_reference(2, 5, 0.01, PARAMS), 0.01, x0=np.tile(hover_state(), (2, 1)))
    assert hovering.saturated_share == 0.0


def _run(module: str, root: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONHASHSEED="0")
    return subprocess.run([sys.executable, "-m", f"stages.{module}", f"artifacts_dir={root}", "progress=false",
                           *overrides], cwd=REPO, capture_output=True, text=True, env=env, timeout=300)


def test_stress_stage_scores_every_controller_and_is_deterministic(tmp_path: Path):
    tiny = ["simulate.train.families=[helix]", "simulate.train.yaw_modes=[zero]", "simulate.train.n_per_case=2",
            "simulate.test.families=[helix]", "simulate.test.yaw_modes=[zero]", "simulate.test.n_per_case=1",
            "simulate.duration=3.0"]
    for stage in ("simulate", "lift", "identify", "design"):
        proc = _run(stage, tmp_path, *tiny)
        assert proc.returncode == 0, proc.stderr
    stress = ["stress.fast.n_flights=2", "stress.fast.duration=1.0", "stress.fast.score_after=0.2",
              "stress.hover.n_trials=3", "stress.hover.duration=1.0", "stress.mismatch.flights.n_flights=2",
              "stress.mismatch.flights.duration=1.0", "stress.mismatch.flights.score_after=0.2",
              "stress.mismatch.hover.n_trials=2", "stress.mismatch.hover.duration=1.0",
              "stress.online.n_flights=2", "stress.online.duration=1.0", "stress.online.change_at=0.5",
              "stress.online.settle=0.1", "stress.online.mcap_flights=1", "controller=[koopman_mpc,pid]"]
    proc = _run("stress", tmp_path, *stress)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "stress/hover.csv") as f:
        hover = list(csv.DictReader(f))
    assert [r["controller"] for r in hover] == ["koopman_mpc", "pid"]
    assert all(0.0 <= float(r["saturated_share"]) <= 1.0 for r in hover)
    with open(tmp_path / "stress/fast.csv") as f:
        assert {r["group"] for r in csv.DictReader(f)} == {"position", "velocity", "euler", "angular_velocity"}
    with open(tmp_path / "stress/mismatch_hover.csv") as f:
        assert [int(r["n_trials"]) for r in csv.DictReader(f)] == [2, 2]
    with open(tmp_path / "stress/online.csv") as f:
        online = list(csv.DictReader(f))
    assert [r["controller"] for r in online[:3]] == ["frozen", "offset_free", "online"]
    assert len({r["scenario"] for r in online}) == 5 and all(int(r["n_flights"]) == 2 for r in online)
    stats = json.loads((tmp_path / "stress/stats.json").read_text())
    assert set(stats) == {"koopman_mpc", "online"} and stats["koopman_mpc"]["hover"]["steps"] == 3 * 100
    assert stats["online"]["online payload +30%"]["redesigns"] == 2 * 9  # every 10 steps of 100, two flights
    assert stats["koopman_mpc"]["mismatch_hover"]["steps"] == 2 * 100
    first = {p.name: p.read_bytes() for p in (tmp_path / "stress").iterdir() if p.is_file()}
    proc = _run("stress", tmp_path, *stress, "force=true")
    assert proc.returncode == 0, proc.stderr
    assert {p.name: p.read_bytes() for p in (tmp_path / "stress").iterdir() if p.is_file()} == first
    bad = _run("stress", tmp_path, *stress, "stress.fast.ranges.radius=[2,1]")
    assert bad.returncode == 2 and "stress.fast" in bad.stderr and "Traceback" not in bad.stderr
    bad = _run("stress", tmp_path, *stress, "stress.mismatch.flights.score_after=5")
    assert bad.returncode == 2 and "stress.mismatch.flights.score_after: must be in [0, 1) s" in bad.stderr
    bad = _run("stress", tmp_path, *stress, "stress.mismatch.mass_scale=3")
    assert bad.returncode == 2 and "stress.mismatch.mass_scale: must be < 2" in bad.stderr


def test_the_mismatched_vehicle_falls_and_turns_as_its_mass_and_inertia_say():
    """At the nominal hover thrust a vehicle 1.25 x as heavy accelerates down at g (1 - 1/1.25);
    a torque turns a vehicle 2 x as inert at half the nominal rate. Both are exact for constant
    forces under RK4; the motor limits stay the nominal ones."""
    from pipeline.stress import mismatched

    heavy = mismatched(PARAMS, 1.25, 2.0)
    assert heavy.thrust_max == PARAMS.thrust_max and heavy.mass == pytest.approx(1.25 * PARAMS.mass)

    class _Constant:
        def __init__(self, u):
            self.u = np.asarray(u, dtype=float)

        def reset(self, n: int) -> None:
            pass

        def __call__(self, x, ref):
            return np.tile(self.u, (x.shape[0], 1))

    steps, dt = 20, 0.01
    ref = hover_reference(1, steps, dt, PARAMS)
    x0 = hover_state()[None]
    xs, _ = simulate(heavy, _Constant([PARAMS.hover_thrust] * 4), ref, dt, x0=x0)
    t = steps * dt
    assert xs[0, -1, 2] == pytest.approx(-0.5 * PARAMS.gravity * (1 - 1 / 1.25) * t**2, rel=1e-9)
    # Motors 0 and 2 (the x-axis pair) against 1 and 3 leave a pure yaw torque c_tau * dT.
    d = 1e-3
    spin = [PARAMS.hover_thrust + d, PARAMS.hover_thrust - d] * 2
    rates = [simulate(p, _Constant(spin), ref, dt, x0=x0)[0][0, -1, 12] for p in (PARAMS, mismatched(PARAMS, 1.0, 2.0))]
    assert rates[1] == pytest.approx(rates[0] / 2.0, rel=1e-9) and abs(rates[0]) > 0


@pytest.mark.parametrize(("scales", "needle"), [
    ((0.0, 1.0), "mismatch.mass_scale: must be a finite number > 0"),
    ((1.0, float("inf")), "mismatch.inertia_scale: must be a finite number > 0"),
    ((2.0, 1.0), "mismatch.mass_scale: must be < 2"),
])
def test_mismatch_scales_that_make_no_vehicle_are_refused(scales, needle):
    from pipeline.errors import ConfigError
    from pipeline.stress import mismatched

    with pytest.raises(ConfigError) as err:
        mismatched(PARAMS, *scales)
    assert needle in str(err.value)


def test_the_mismatch_hover_reference_carries_the_nominal_feedforward():
    """A controller that applies only the reference's feedforward holds the heavy vehicle up if
    the reference was computed for it, and lets it fall (1 s: ~0.8 m) if, as in the mismatch
    scenario, the reference is the nominal vehicle's: what the controllers believe."""
    from pipeline.evaluation import hover_recovery
    from pipeline.stress import mismatched

    class _Feedforward:
        def reset(self, n: int) -> None:
            pass

        def __call__(self, x, ref):
            return ref.u

    heavy = mismatched(PARAMS, 1.2, 1.0)
    x0 = hover_state()[None]
    held = hover_recovery(heavy, {"ff": _Feedforward()}, x0, 100, 0.01, 0.05, 0.1)[0]
    fell = hover_recovery(heavy, {"ff": _Feedforward()}, x0, 100, 0.01, 0.05, 0.1, reference_params=PARAMS)[0]
    assert held["n_success"] == 1 and held["max_final_position_error"] < 1e-9
    expected = 0.5 * PARAMS.gravity * (1 - 1 / 1.2) * 1.0**2
    assert fell["n_success"] == 0 and fell["max_final_position_error"] == pytest.approx(expected, rel=1e-6)
