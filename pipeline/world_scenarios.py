"""Hover in a non-ideal world under growing mean wind, a payload step and a motor fault.

Two tables beside the evaluation's (``evaluate`` writes them where its world is not ideal):
:func:`wind_levels` holds hover at each mean-wind level (given as the drag force the wind puts on
the vehicle at hover, N) and scores the position RMS after a transient, the steady offset and
divergence; :func:`disturbances` holds hover through a payload step and through a motor fault
and scores whether, and how fast, each controller gets back within a tolerance.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.controllers import Controller
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.metrics import bootstrap_mean_ci
from pipeline.simulation import DivergenceLimits, simulate_each
from pipeline.trajectories import hover_reference
from pipeline.world import MotorFault, Payload, World

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ScenarioSettings:
    """What :func:`wind_levels` and :func:`disturbances` fly (config ``evaluate.world_scenarios``).

    Attributes
    ----------
    n_trials
        Hover trials per controller and condition (random heading each; the same trials, wind
        and sensor errors for every controller).
    duration
        Seconds per trial.
    score_after
        Seconds left out of the wind levels' position RMS (the wind's onset transient).
    steady_window
        The steady offset is the norm of the mean position error over the last this many seconds.
    wind_forces
        Mean-wind levels as the drag force at hover, N (speed = force / the world's body-x drag).
    event_time
        When the payload is added and when the motor fails, s.
    payload_scale
        Mass and inertia after the payload step, as multiples of the nominal ones.
    fault_motor, fault_efficiency
        The motor that fails and the share of its thrust it keeps.
    tolerance, recovery_time
        A trial recovers when, within ``recovery_time`` s of the event, its position error comes
        within ``tolerance`` m and stays there to the end.
    """

    n_trials: int
    duration: float
    score_after: float
    steady_window: float
    wind_forces: tuple[float, ...]
    event_time: float
    payload_scale: float
    fault_motor: int
    fault_efficiency: float
    tolerance: float
    recovery_time: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "ScenarioSettings":
        """The settings of an ``evaluate.world_scenarios`` section, validated."""
        try:
            out = cls(**{**cfg, "wind_forces": tuple(float(f) for f in cfg["wind_forces"])})
        except TypeError as err:
            raise ConfigError("world_scenarios", f"invalid entries: {err}") from None
        out.validate()
        return out

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an invalid value."""
        if isinstance(self.n_trials, bool) or not isinstance(self.n_trials, int) or self.n_trials < 1:
            raise ConfigError("n_trials", f"must be an integer >= 1, got {self.n_trials!r}")
        for key in ("duration", "tolerance", "recovery_time", "steady_window"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) > 0):
                raise ConfigError(key, f"must be > 0, got {getattr(self, key)}")
        for key in ("score_after", "event_time"):
            if not 0 <= getattr(self, key) < self.duration:
                raise ConfigError(key, f"must be in [0, duration = {self.duration:g}) s, got {getattr(self, key)}")
        if self.steady_window > self.duration:
            raise ConfigError("steady_window", f"must be <= duration = {self.duration:g} s, got {self.steady_window}")
        if not self.wind_forces or any(not (math.isfinite(f) and f >= 0) for f in self.wind_forces):
            raise ConfigError("wind_forces", f"must be a non-empty list of forces >= 0 N, got {list(self.wind_forces)}")
        if not (math.isfinite(self.payload_scale) and self.payload_scale >= 1.0):
            raise ConfigError("payload_scale", f"must be >= 1, got {self.payload_scale}")
        try:
            MotorFault(self.event_time, self.fault_motor, self.fault_efficiency).validate()
        except ConfigError as err:
            raise ConfigError(f"fault_{err.key}", err.message) from None


def _trials(settings: ScenarioSettings, params: QuadrotorParams, dt: float, rng: np.random.Generator):
    yaw = rng.uniform(-np.pi, np.pi, size=settings.n_trials)
    ref = hover_reference(settings.n_trials, int(round(settings.duration / dt)), dt, params, yaw=yaw)
    return ref, [f"hover/{i}" for i in range(settings.n_trials)]


def _ci(values: Array, boot: tuple[int, float, np.random.Generator]) -> tuple[float, float]:
    n_boot, level, rng = boot
    if values.size == 0:
        return math.nan, math.nan
    return bootstrap_mean_ci(values, None, n_boot, level, rng)


def wind_levels(
    params: QuadrotorParams, controllers: Mapping[str, Callable[[], Controller]], world: World, dt: float,
    settings: ScenarioSettings, seed: Sequence[int], limits: DivergenceLimits | None, n_boot: int, level: float,
) -> list[dict[str, Any]]:
    """Hover in ``world`` with its mean wind set to each of ``settings.wind_forces``.

    Returns
    -------
    list of dict
        Per controller and level: ``wind_force`` (N), ``wind_speed`` (m/s), ``n_trials``,
        ``n_diverged``, ``position_rms`` (m, mean over trials that did not diverge) with its CI,
        ``steady_offset`` (m) with its CI and its max.
    """
    if not world.drag[0] > 0:
        raise ConfigError("world.drag", "wind levels need drag along body x > 0 (the wind acts through it)")
    rng = np.random.default_rng([*map(int, seed), 0])
    ref, labels = _trials(settings, params, dt, rng)
    start = int(round(settings.score_after / dt))
    tail = int(round(settings.steady_window / dt))
    boot = (n_boot, level, np.random.default_rng([*map(int, seed), 1]))
    rows = []
    for force in settings.wind_forces:
        speed = force / world.drag[0]
        wind = dataclasses.replace(world.wind, speed=speed, turbulence=world.wind.turbulence and speed > 0)
        flown_world = dataclasses.replace(world, wind=wind)
        for name, build in controllers.items():
            flown, _ = simulate_each(params, build(), ref, dt, labels=labels, limits=limits, world=flown_world,
                                     world_seed=seed)
            kept = [(i, xu[0]) for i, xu in enumerate(flown) if xu is not None]
            rms = np.array([math.sqrt(np.mean(np.sum((x[start:, 0:3] - ref.x[i, start:, 0:3]) ** 2, axis=1)))
                            for i, x in kept])
            offset = np.array([float(np.linalg.norm(np.mean(x[-tail:, 0:3] - ref.x[i, -tail:, 0:3], axis=0)))
                               for i, x in kept])
            rows.append({
                "controller": name, "wind_force": force, "wind_speed": speed, "n_trials": len(flown),
                "n_diverged": len(flown) - len(kept),
                "position_rms": float(rms.mean()) if rms.size else math.nan,
                **dict(zip(("position_rms_ci_low", "position_rms_ci_high"), _ci(rms, boot))),
                "steady_offset": float(offset.mean()) if offset.size else math.nan,
                **dict(zip(("steady_offset_ci_low", "steady_offset_ci_high"), _ci(offset, boot))),
                "steady_offset_max": float(offset.max()) if offset.size else math.nan,
            })
    return rows


def disturbances(
    params: QuadrotorParams, controllers: Mapping[str, Callable[[], Controller]], world: World, dt: float,
    settings: ScenarioSettings, seed: Sequence[int], limits: DivergenceLimits | None, n_boot: int, level: float,
) -> list[dict[str, Any]]:
    """Hover in ``world`` through nothing (the baseline), a payload step and a motor fault.

    Returns
    -------
    list of dict
        Per controller and event: ``event``, ``n_trials``, ``n_diverged``, ``n_recovered`` (back
        within ``tolerance`` within ``recovery_time`` of the event and staying there),
        ``max_error_after`` (m, mean over trials of the largest position error after the event)
        with its CI, ``recovery_time`` (s, mean over the trials that recovered).
    """
    rng = np.random.default_rng([*map(int, seed), 2])
    ref, labels = _trials(settings, params, dt, rng)
    k_event = int(math.ceil(settings.event_time / dt - 1e-9))
    scale = settings.payload_scale
    events = {
        "none": world,
        f"payload x{scale:g}": dataclasses.replace(world, payload=Payload(
            settings.event_time, params.mass * (scale - 1.0), tuple(j * (scale - 1.0) for j in params.inertia))),
        f"motor {settings.fault_motor} at {settings.fault_efficiency:.0%}": dataclasses.replace(
            world, motor_fault=MotorFault(settings.event_time, settings.fault_motor, settings.fault_efficiency)),
    }
    boot = (n_boot, level, np.random.default_rng([*map(int, seed), 3]))
    rows = []
    for event, flown_world in events.items():
        for name, build in controllers.items():
            flown, _ = simulate_each(params, build(), ref, dt, labels=labels, limits=limits, world=flown_world,
                                     world_seed=seed)
            peaks, times = [], []
            for i, xu in enumerate(flown):
                if xu is None:
                    continue
                err = np.linalg.norm(xu[0][k_event:, 0:3] - ref.x[i, k_event:, 0:3], axis=1)
                peaks.append(float(err.max()))
                outside = np.flatnonzero(err > settings.tolerance)
                back = 0 if outside.size == 0 else int(outside[-1]) + 1
                if back < err.size and back * dt <= settings.recovery_time:
                    times.append(back * dt)
            peak = np.array(peaks)
            rows.append({
                "controller": name, "event": event, "n_trials": len(flown),
                "n_diverged": sum(xu is None for xu in flown), "n_recovered": len(times),
                "max_error_after": float(peak.mean()) if peak.size else math.nan,
                **dict(zip(("max_error_after_ci_low", "max_error_after_ci_high"), _ci(peak, boot))),
                "recovery_time": float(np.mean(times)) if times else math.nan,
            })
    return rows
