"""Where the motor limits bind: very fast flights and hover recovery from large offsets; a true
vehicle that is not the one the models and controllers were built for; and a vehicle that
changes in flight (payload added or dropped, a weak motor, a larger airframe: :func:`fly_online`).

The controllers of the registry fly (a) fast reference flights drawn from a trajectory family
with its own parameter ranges and (b) hover recoveries from large random offsets, and are scored
as in :mod:`pipeline.evaluation` (tracking RMS per state group after the start transient, hover
success), plus how often their commands sat on a motor limit (:class:`LimitMonitor`): the share
that shows the limits bind. Applied thrusts never leave the limits (the simulator clips); for the
MPC the stats say whether its own plan respected them (``max_bound_violation``). The mismatch
scenario flies the same two kinds of test on :func:`mismatched` parameters: the controllers,
their model and the references keep the nominal vehicle.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import dataclasses
from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.controllers import Controller
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.errors import ConfigError
from pipeline.evaluation import hover_recovery, tracking_errors
from pipeline.lqr_control import perturb
from pipeline.metrics import bootstrap_mean_ci
from pipeline.simulation import DivergenceLimits, simulate_each
from pipeline.trajectories import Reference, ReferenceSample
from pipeline.world import MotorFault, Payload, World

Array = NDArray[np.float64]

#: A command within this distance (N) of a motor limit counts as saturated.
SATURATION_TOL = 1e-9


class LimitMonitor:
    """A controller that counts how many of another controller's motor commands sit on a limit.

    Parameters
    ----------
    controller
        The controller monitored (its commands pass unchanged).
    params
        Vehicle parameters (the limits).
    """

    def __init__(self, controller: Controller, params: QuadrotorParams) -> None:
        self.controller = controller
        self.params = params
        self.commands = 0
        self.saturated = 0
        self._active: NDArray[np.bool_] | None = None

    def reset(self, n_vehicles: int) -> None:
        self.controller.reset(n_vehicles)
        self._active = None

    def freeze(self, frozen: NDArray[np.bool_]) -> None:
        """Leave the flights ``frozen`` (K,) (diverged, :func:`pipeline.simulation.simulate_each`)
        out of the counts; forwarded to the monitored controller."""
        self._active = ~frozen
        hook = getattr(self.controller, "freeze", None)
        if hook is not None:
            hook(frozen)

    def preview(self, reference: Reference) -> None:
        """Forwarded to the monitored controller when it previews
        (:func:`pipeline.controllers.start_flight`)."""
        preview = getattr(self.controller, "preview", None)
        if preview is not None:
            preview(reference)

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        u = self.controller(x, ref)
        p = self.params
        at_limit = (u <= p.motor_thrust_min + SATURATION_TOL) | (u >= p.thrust_max - SATURATION_TOL)
        if self._active is not None:
            at_limit = at_limit[self._active]
        self.commands += at_limit.size
        self.saturated += int(at_limit.sum())
        return u

    @property
    def saturated_share(self) -> float:
        """Share of motor commands on a limit so far."""
        return self.saturated / self.commands if self.commands else 0.0


def mismatched(params: QuadrotorParams, mass_scale: float, inertia_scale: float) -> QuadrotorParams:
    """The true vehicle of the mismatch scenario: ``params`` with the mass scaled by
    ``mass_scale`` and every inertia by ``inertia_scale``, the motors and their limits unchanged.

    Raises
    ------
    ConfigError
        ``mass_scale`` or ``inertia_scale`` not a finite number > 0 (keys ``mismatch.*``), or a
        vehicle the motors cannot hold up (hover thrust at the upper limit).
    """
    for key, value in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < np.inf:
            raise ConfigError(f"mismatch.{key}", f"must be a finite number > 0, got {value!r}")
    lift = params.thrust_max / params.hover_thrust
    if not mass_scale < lift:
        raise ConfigError("mismatch.mass_scale", f"must be < {lift:.3g}: the motors' {params.thrust_max:.4g} N "
                          f"each could not hold up {mass_scale:g} x the mass")
    return dataclasses.replace(params, mass=params.mass * mass_scale,
                               inertia=tuple(j * inertia_scale for j in params.inertia),
                               motor_thrust_max=params.thrust_max)


@dataclass(frozen=True)
class StressSettings:
    """What :func:`stress_test` flies.

    Attributes
    ----------
    score_after
        Seconds of each fast flight left out of the tracking RMS (start transient).
    hover_trials, hover_duration
        Hover recoveries and their length, s.
    hover_offset
        Bounds of the random initial error (12,): position m, velocity m/s, attitude rad,
        angular velocity rad/s, each block's magnitude ~ U(0, bound) in a uniform direction.
    success_position, success_attitude
        Final position error (m) and attitude error angle (rad) of a successful recovery.
    """

    score_after: float
    hover_trials: int
    hover_duration: float
    success_position: float
    success_attitude: float

    def validate(self, duration: float, dt: float, flights: str = "fast", hover: str = "hover") -> None:
        """Raise ConfigError for values that do not fit flights of ``duration`` s, keyed by the
        config blocks ``flights`` and ``hover`` and the field."""
        if not 0.0 <= self.score_after < duration:
            raise ConfigError(f"{flights}.score_after", f"must be in [0, {duration:g}) s, got {self.score_after}")
        if isinstance(self.hover_trials, bool) or self.hover_trials < 1:
            raise ConfigError(f"{hover}.n_trials", f"must be >= 1, got {self.hover_trials}")
        if round(self.hover_duration / dt) < 1:
            raise ConfigError(f"{hover}.duration", f"must be >= dt = {dt:g} s, got {self.hover_duration}")
        for key in ("success_position", "success_attitude"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"{hover}.{key}", f"must be > 0, got {getattr(self, key)}")


def stress_test(params: QuadrotorParams, builders: Mapping[str, Callable[[], Controller]],
                fast: Reference, fast_offsets: Array, hover_offsets: Array, hover_yaw: Array,
                dt: float, settings: StressSettings,
                limits: DivergenceLimits | None = None, label: str = "fast",
                nominal: QuadrotorParams | None = None,
                ) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, Any], dict[str, list[str]]]:
    """Fly every controller on the fast references and the hover recoveries.

    Parameters
    ----------
    params
        Parameters of the vehicle flown (the true one: :func:`mismatched` for the mismatch
        scenario; the controllers carry their own).
    builders
        Name -> builder of a fresh controller (:func:`pipeline.controller_registry.controller_builders`).
    fast
        The fast reference flights.
    fast_offsets : (K, 12) array
        Initial error of each fast flight from its reference's start.
    hover_offsets : (n, 12) array
        Initial errors of the hover trials from hover at the origin ...
    hover_yaw : (n,) array
        ... at these headings, rad.
    dt
        Control period, s.
    settings
        :class:`StressSettings`.
    limits
        When a flight or trial counts as diverged (:class:`~pipeline.simulation.DivergenceLimits`).
    label
        Prefix of the flights' names in the divergence notes (``"fast/3"``).
    nominal
        The vehicle the controllers and the references (their feedforward) assume, when it is
        not ``params`` (the mismatch scenario); ``fast`` must be computed for it too.

    Returns
    -------
    fast_rows
        Per controller and state group: ``rms_mean``, ``rms_max`` after ``score_after``,
        ``n_flights``, ``n_diverged``, ``saturated_share``.
    hover_rows
        Per controller: :func:`~pipeline.evaluation.hover_recovery`'s row plus ``saturated_share``.
    stats
        Controller -> ``{"fast": ..., "hover": ...}`` solver statistics of controllers that keep
        them (the MPC's ``stats``).
    notes
        Controller -> the divergence messages of its fast flights that diverged.
    """
    start = int(round(settings.score_after / dt))
    x0 = perturb(np.stack([hover_state(yaw=float(y)) for y in hover_yaw]), hover_offsets)
    x0_fast = perturb(fast.x[:, 0], fast_offsets)
    hover_steps = int(round(settings.hover_duration / dt))
    fast_rows, hover_rows, stats, notes = [], [], {}, {}
    for name, build in builders.items():
        monitor = LimitMonitor(build(), params)
        flown, fast_notes = simulate_each(params, monitor, fast, dt, x0=x0_fast,
                                          labels=[f"{label}/{i}" for i in range(fast.n_flights)], limits=limits)
        notes[name] = [n for n in fast_notes if n]
        n_div = sum(xu is None for xu in flown)
        for group, err in tracking_errors(flown, fast, start).items():
            fast_rows.append({"controller": name, "group": group, **err, "n_flights": fast.n_flights,
                              "n_diverged": n_div, "saturated_share": monitor.saturated_share})
        hover_monitor = LimitMonitor(build(), params)
        row = hover_recovery(params, {name: hover_monitor}, x0, hover_steps, dt, settings.success_position,
                             settings.success_attitude, yaw=hover_yaw, limits=limits,
                             reference_params=nominal)[0]
        hover_rows.append({**row, "saturated_share": hover_monitor.saturated_share})
        for phase, m in (("fast", monitor), ("hover", hover_monitor)):
            if hasattr(m.controller, "stats"):
                stats.setdefault(name, {})[phase] = m.controller.stats.to_dict()
    return fast_rows, hover_rows, stats, notes



# --------------------------------------------------------------------------------------------
# a vehicle that changes in flight
# --------------------------------------------------------------------------------------------

def scaled_vehicle(params: QuadrotorParams, size: float, mass_exponent: float, inertia_exponent: float) -> QuadrotorParams:
    """``params`` scaled to ``size`` times the length: arm and rotor torque constant by ``size``,
    mass by ``size ** mass_exponent``, inertia by ``size ** inertia_exponent`` (geometric
    similarity: 3 and 5), motor limits keeping the thrust-to-weight ratio.

    Raises
    ------
    ConfigError
        A scale or exponent that is not a finite number (scale > 0), keys ``online.large_vehicle.*``.
    """
    for key, value, low in (("size", size, 0.0), ("mass_exponent", mass_exponent, -np.inf),
                            ("inertia_exponent", inertia_exponent, -np.inf)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (low < value < np.inf):
            raise ConfigError(f"online.large_vehicle.{key}", f"must be a finite number{' > 0' if low == 0 else ''}, "
                              f"got {value!r}")
    mass = size ** mass_exponent
    return dataclasses.replace(params, mass=params.mass * mass, inertia=tuple(j * size ** inertia_exponent
                                                                            for j in params.inertia),
                               arm_length=params.arm_length * size, c_tau=params.c_tau * size,
                               motor_thrust_max=params.thrust_max * mass)


@dataclass(frozen=True)
class PayloadDrop(World):
    """A world whose vehicle carries ``payload`` (mass, inertia added) until ``drop_time`` s and
    flies without it from then on (:class:`~pipeline.world.Payload` only adds)."""

    carried: Payload = dataclasses.field(default_factory=Payload)
    drop_time: float = 0.0

    @property
    def ideal(self) -> bool:
        return False

    def vehicle_at(self, params: QuadrotorParams, step: int, dt: float) -> QuadrotorParams:
        return self.carried.vehicle(params) if step < int(np.ceil(self.drop_time / dt - 1e-9)) else params


@dataclass(frozen=True)
class OnlineScenario:
    """One row group of ``stress/online.csv``: the vehicle flown and what changes when.

    Attributes
    ----------
    name
        Scenario name in the table.
    plant
        Parameters of the vehicle flown from t = 0 (the controllers keep the nominal ones).
    world
        The world flown in (its payload step, drop or motor fault).
    change_at
        When the vehicle changes, s (0: it differs from the start).
    """

    name: str
    plant: QuadrotorParams
    world: World
    change_at: float


def online_scenarios(params: QuadrotorParams, cfg: Mapping[str, Any], world: World | None = None) -> list[OnlineScenario]:
    """The scenarios of config section ``stress.online`` (keys ``change_at``, ``payload_scale``,
    ``fault_motor``, ``fault_efficiencies``, ``large_vehicle.{size, mass_exponent, inertia_exponent}``):
    payload added, payload dropped, one motor at each efficiency, and the scaled vehicle, each in
    ``world`` (default the ideal one) with its own payload and fault."""
    base = World() if world is None else world
    t, scale = float(cfg["change_at"]), float(cfg["payload_scale"])
    if not scale >= 1.0:
        raise ConfigError("online.payload_scale", f"must be >= 1, got {scale}")
    payload = Payload(t, params.mass * (scale - 1.0), tuple(j * (scale - 1.0) for j in params.inertia))
    large = cfg["large_vehicle"]
    base = dataclasses.replace(base, payload=Payload(), motor_fault=MotorFault())
    drop = PayloadDrop(**{f.name: getattr(base, f.name) for f in dataclasses.fields(World)},
                       carried=dataclasses.replace(payload, time=0.0), drop_time=t)
    out = [OnlineScenario(f"payload +{scale - 1:.0%}", params, dataclasses.replace(base, payload=payload), t),
           OnlineScenario(f"payload -{scale - 1:.0%}", params, drop, t)]
    for eff in cfg["fault_efficiencies"]:
        try:
            fault = MotorFault(t, int(cfg["fault_motor"]), float(eff))
            fault.validate()
        except ConfigError as err:
            raise ConfigError(f"online.fault_{err.key}", err.message) from None
        out.append(OnlineScenario(f"motor {fault.motor} at {fault.efficiency:.0%}", params,
                                  dataclasses.replace(base, motor_fault=fault), t))
    size = large["size"]
    out.append(OnlineScenario(f"vehicle x{size:g}", scaled_vehicle(params, size, large["mass_exponent"],
                                                                  large["inertia_exponent"]), base, 0.0))
    return out


def recovery_time(error: Array, start: int, dt: float, tolerance: float) -> float:
    """Seconds after step ``start`` until ``error`` (N+1,) stays within ``tolerance`` to the end
    (0 if it never leaves; inf if it is outside at the end)."""
    outside = np.flatnonzero(error[start:] > tolerance)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    return math.inf if start + last == error.size - 1 else (last + 1) * dt


def held_errors(trace: Mapping[str, list[Array]], key: str) -> Array:
    """(steps, K) ``trace[key]`` with each step that folded no snapshot in (NaN) holding the last
    value before it (NaN before the first)."""
    values = np.array(trace[key], dtype=np.float64)
    seen = np.isfinite(values)
    last = np.maximum.accumulate(np.where(seen, np.arange(len(values))[:, None], -1), axis=0)
    held = np.take_along_axis(values, np.maximum(last, 0), axis=0)
    return np.where(last >= 0, held, np.nan)


def _one_step_errors(trace: Mapping[str, list[Array]] | None, notes: Sequence[str], k_change: int, k_settle: int,
                     k_after: int, dt: float) -> dict[str, float]:
    keys = ("one_step_error_before", "one_step_error_after", "frozen_one_step_error_after", "one_step_recovery_s")
    if trace is None or not trace["error"]:
        return dict.fromkeys(keys, math.nan)
    own, frozen = held_errors(trace, "error"), held_errors(trace, "error_frozen")
    before, after, after_frozen, times = [], [], [], []
    for i, note in enumerate(notes):
        if note:
            times.append(math.inf)
            continue
        after.append(float(np.nanmedian(own[k_change + k_after:, i])))
        after_frozen.append(float(np.nanmedian(frozen[k_change + k_after:, i])))
        if k_change <= k_settle:  # a vehicle different from the start has no nominal error to return to
            continue
        nominal = float(np.nanmedian(own[k_settle:k_change, i]))
        before.append(nominal)
        times.append(recovery_time(np.nan_to_num(own[:, i], nan=math.inf), k_change, dt, 2.0 * nominal))
    med = (lambda v: float(np.median(v)) if v else math.nan)
    return dict(zip(keys, (med(before), med(after), med(after_frozen), med(times))))


def fly_online(scenario: OnlineScenario, builders: Mapping[str, Callable[[], Controller]], reference: Reference,
               dt: float, tolerance: float, settle: float, seed: Sequence[int], limits: DivergenceLimits | None,
               n_boot: int, level: float, prediction_after: float = 5.0) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
    """Fly every controller through one scenario.

    Returns
    -------
    rows
        Per controller: ``scenario``, ``controller``, ``n_flights``, ``n_diverged``,
        ``recovery_time_s`` (median over flights of :func:`recovery_time` after the change, inf
        when more than half never recover; a diverged flight never does), ``n_recovered``,
        ``pos_rms_before`` (m, mean over flights of the position RMS before the change, from
        ``settle`` s on; NaN without a before), ``pos_rms_after`` (m, from ``change_at + settle``
        to the end) with its bootstrap CI; for a controller that keeps a trace (the online one),
        ``one_step_error_before`` (median over flights of the median RMS scaled one-step error of
        its model from ``settle`` s to the change), ``one_step_error_after`` and
        ``frozen_one_step_error_after`` (the same from ``change_at + prediction_after`` s to the
        end, of its model and of the identified one on the same snapshots), and
        ``one_step_recovery_s`` (median over flights of the time after the change until its
        model's error stays within twice its value before; inf if never; NaN, as the before,
        when the vehicle differs from the start).
    flown
        Controller -> ``(flights, notes, traces)``: what :func:`pipeline.simulation.simulate_each`
        flew (partial records of diverged flights) and the online controller's trace (or None).
    stats
        Controller -> its statistics (``stats.to_dict()``), where it keeps them.
    """
    k_change = int(round(scenario.change_at / dt))
    k_settle = int(round(settle / dt))
    labels = [f"{scenario.name}/{i}" for i in range(reference.n_flights)]
    rng = np.random.default_rng([*map(int, seed), 4])
    rows, flown_all, stats = [], {}, {}
    for name, build in builders.items():
        controller = build()
        flown, notes = simulate_each(scenario.plant, controller, reference, dt, labels=labels, limits=limits,
                                     partial=True, world=scenario.world, world_seed=seed)
        times, before, after = [], [], []
        for i, (x, _) in enumerate(flown):
            err = np.linalg.norm(x[:, 0:3] - reference.x[i, :x.shape[0], 0:3], axis=1)
            if notes[i]:
                times.append(math.inf)
                continue
            times.append(recovery_time(err, k_change, dt, tolerance))
            if k_change > k_settle:
                before.append(math.sqrt(float(np.mean(err[k_settle:k_change] ** 2))))
            after.append(math.sqrt(float(np.mean(err[k_change + k_settle:] ** 2))))
        n_div = sum(bool(n) for n in notes)
        after_arr = np.array(after)
        ci = bootstrap_mean_ci(after_arr, None, n_boot, level, rng) if after_arr.size else (math.nan, math.nan)
        rows.append({"scenario": scenario.name, "controller": name, "n_flights": reference.n_flights,
                     "n_diverged": n_div, "recovery_time_s": float(np.median(times)),
                     "n_recovered": int(np.isfinite(times).sum()),
                     "pos_rms_before": float(np.mean(before)) if before else math.nan,
                     "pos_rms_after": float(after_arr.mean()) if after_arr.size else math.nan,
                     "pos_rms_after_ci_low": ci[0], "pos_rms_after_ci_high": ci[1]})
        inner = getattr(controller, "controller", controller)
        trace = getattr(inner, "trace", None)
        rows[-1].update(_one_step_errors(trace, notes, k_change, k_settle, int(round(prediction_after / dt)), dt))
        flown_all[name] = (flown, notes, trace)
        if hasattr(inner, "stats"):
            stats[name] = inner.stats.to_dict()
    return rows, flown_all, stats
