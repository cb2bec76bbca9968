"""The evaluation: open-loop NRMSE tables, closed-loop tracking and hover recovery of any controllers.

:func:`evaluate` is the whole evaluation of one experiment (which tables, which flights, which
controllers); the ``evaluate`` stage only reads its inputs, calls it and writes what it returns.
Controllers come in as a mapping ``name -> zero-argument builder`` (a controller registry plugs
in there); each builder is called once per closed-loop experiment, so a stateful controller
starts fresh.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.artifacts import load_npz
from pipeline.bilinear import Bilinear
from pipeline.controllers import Controller
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError, DataError
from pipeline.lqr_control import perturb, sample_offsets, state_error
from pipeline.metrics import (
    MEAN_ROW, bootstrap_mean_ci, nrmse_by_group, nrmse_by_horizon, rms_error_by_group, signal_rms_by_group,
)
from pipeline.observables import Lifting
from pipeline.prediction import predict_windows, sample_windows_per_flight
from pipeline.schemas import TRAJECTORIES
from pipeline.simulation import DivergenceLimits, simulate_each
from pipeline.state import STATE_GROUPS
from pipeline.tables import PAPER_NRMSE
from pipeline.trajectories import Reference, hover_reference
from pipeline.world import World

Array = NDArray[np.float64]
#: A controller to evaluate: built on demand, once per closed-loop experiment.
ControllerBuilder = Callable[[], Controller]
#: Units of each state group's absolute errors.
GROUP_UNITS: dict[str, str] = {"position": "m", "velocity": "m/s", "euler": "rad", "angular_velocity": "rad/s"}
# Seed streams of the evaluation, below the run's seed.
_WINDOW_STREAM, _CURVE_STREAM, _OFFSET_STREAM, _HOVER_STREAM, _BOOTSTRAP_STREAM, _WORLD_STREAM = range(6)


@dataclass(frozen=True)
class Offsets:
    """Bounds of random initial errors: uniform direction, magnitude ~ U(0, bound) per block.

    Attributes
    ----------
    position, velocity, attitude, angular_velocity
        m, m/s, rad (rotation about a random axis), rad/s.
    """

    position: float
    velocity: float
    attitude: float
    angular_velocity: float

    @classmethod
    def from_config(cls, bounds: Mapping[str, float]) -> "Offsets":
        """From a config's ``position`` (m), ``velocity`` (m/s), ``attitude_deg``, ``angular_velocity`` (rad/s)."""
        return cls(bounds["position"], bounds["velocity"], np.radians(bounds["attitude_deg"]),
                   bounds["angular_velocity"])

    def sample(self, rng: np.random.Generator, n: int) -> Array:
        """Error states (n, 12)."""
        return sample_offsets(rng, n, self.position, self.velocity, self.attitude, self.angular_velocity)


@dataclass(frozen=True)
class EvaluationSettings:
    """What the evaluation computes.

    Attributes
    ----------
    horizons
        Open-loop prediction horizons of the NRMSE tables, steps.
    windows_per_flight
        Prediction windows per held-out flight and horizon (random starts).
    max_horizon
        Length of the NRMSE-against-horizon curve, steps.
    closed_loop_duration
        Seconds of each held-out flight flown in closed loop.
    closed_loop_offset
        Random initial error of each closed-loop flight.
    hover_trials, hover_duration
        Hover-recovery trials and their length, s.
    hover_offset
        Random initial offset of each hover trial.
    hover_random_heading
        Draw each trial's hover heading from U[-pi, pi) (else heading 0).
    success_position, success_attitude
        Final position error (m) and attitude error angle (rad) of a successful hover recovery.
    n_bootstrap, confidence
        Bootstrap resamples and coverage of the confidence intervals on the means.
    small_signal
        Group -> RMS of the true signal (group units): a row whose median window's true signal
        is below it is flagged as inflated by its small denominator.
    relift_steps
        Open-loop prediction re-lifts its own predicted state every this many steps (``None``:
        lifts the window's first state once), see :func:`~pipeline.prediction.predict_windows`.
    score_after
        Seconds at the start of each closed-loop flight left out of its tracking RMS (the
        transient from the initial error).
    """

    horizons: tuple[int, ...]
    windows_per_flight: int
    max_horizon: int
    closed_loop_duration: float
    closed_loop_offset: Offsets
    hover_trials: int
    hover_duration: float
    hover_offset: Offsets
    hover_random_heading: bool
    success_position: float
    success_attitude: float
    n_bootstrap: int
    confidence: float
    small_signal: Mapping[str, float] = field(default_factory=dict)
    relift_steps: int | None = None
    score_after: float = 0.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], relift_steps: int | None = None) -> "EvaluationSettings":
        """The settings of an ``evaluate`` config section; ``relift_steps`` is the model's."""
        hover = cfg["hover_recovery"]
        return cls(
            horizons=tuple(int(h) for h in cfg["horizons"]), windows_per_flight=int(cfg["windows_per_flight"]),
            max_horizon=int(cfg["max_horizon"]), closed_loop_duration=float(cfg["closed_loop_duration"]),
            closed_loop_offset=Offsets.from_config(cfg["closed_loop_offset"]), hover_trials=int(hover["n_trials"]),
            hover_duration=float(hover["duration"]), hover_offset=Offsets.from_config(hover["offset"]),
            hover_random_heading=bool(hover["random_heading"]), success_position=float(hover["success_position"]),
            success_attitude=float(np.radians(hover["success_attitude_deg"])), n_bootstrap=int(cfg["n_bootstrap"]),
            confidence=float(cfg["confidence"]), small_signal=dict(cfg["small_signal"]),
            relift_steps=relift_steps, score_after=float(cfg["score_after"]))

    def validate(self, n_steps: int, dt: float) -> None:
        """Raise ConfigError (key = field name) for values that do not fit flights of ``n_steps`` steps of ``dt`` s."""
        if not self.horizons or any(not 1 <= int(h) <= n_steps for h in self.horizons):
            raise ConfigError("horizons", f"each must be in [1, {n_steps}] (flight length), got {list(self.horizons)}")
        if not 1 <= self.max_horizon <= n_steps:
            raise ConfigError("max_horizon", f"must be in [1, {n_steps}], got {self.max_horizon}")
        if self.windows_per_flight < 1:
            raise ConfigError("windows_per_flight", f"must be >= 1, got {self.windows_per_flight}")
        if not 1 <= round(self.closed_loop_duration / dt) <= n_steps:
            raise ConfigError("closed_loop_duration", f"must be in (0, {n_steps * dt:g}] s, "
                              f"got {self.closed_loop_duration}")
        if not 0.0 <= self.score_after < self.closed_loop_duration:
            raise ConfigError("score_after", f"must be in [0, {self.closed_loop_duration:g}) s "
                              f"(closed_loop_duration), got {self.score_after}")
        if self.hover_trials < 1:
            raise ConfigError("hover_recovery.n_trials", f"must be >= 1, got {self.hover_trials}")
        if round(self.hover_duration / dt) < 1:
            raise ConfigError("hover_recovery.duration", f"must be >= dt = {dt:g} s, got {self.hover_duration}")
        if not (math.isfinite(self.success_position) and self.success_position > 0):
            raise ConfigError("hover_recovery.success_position",
                              f"must be a distance > 0 (m), got {self.success_position}")
        if not (math.isfinite(self.success_attitude) and self.success_attitude > 0):
            raise ConfigError("hover_recovery.success_attitude_deg",
                              f"must be an angle > 0 (deg), got {math.degrees(self.success_attitude):g}")
        if self.n_bootstrap < 1:
            raise ConfigError("n_bootstrap", f"must be >= 1, got {self.n_bootstrap}")
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError("confidence", f"must be in (0, 1), got {self.confidence}")
        unknown = sorted(set(self.small_signal) - set(STATE_GROUPS))
        if unknown:
            raise ConfigError(f"small_signal.{unknown[0]}", f"not a state group; valid: {', '.join(STATE_GROUPS)}")
        if self.relift_steps is not None and (isinstance(self.relift_steps, bool) or self.relift_steps < 1):
            raise ConfigError("relift_steps", f"must be null or an integer >= 1 (steps), got {self.relift_steps!r}")


@dataclass(frozen=True)
class Flights:
    """Recorded flights and their references: :meth:`load` a ``simulate/trajectories.npz`` (or a
    split of it), or build them :meth:`from_arrays`.

    Attributes
    ----------
    t
        (N+1,) time, s.
    x, u
        (F, N+1, 13) states and (F, N, 4) motor thrusts, N.
    reference
        The references flown (:class:`~pipeline.trajectories.Reference`, F flights); ``None``
        for flights that are only fitted and predicted.
    labels, family, yaw_mode
        (F,) names: flight label, family configuration, heading mode.
    vehicle
        The vehicle flown, where known.
    """

    t: Array
    x: Array
    u: Array
    reference: Reference | None
    labels: Sequence[str]
    family: Sequence[str]
    yaw_mode: Sequence[str]
    vehicle: QuadrotorParams | None = None

    @classmethod
    def from_arrays(cls, x: ArrayLike, u: ArrayLike, dt: float, labels: Sequence[str] | None = None,
                    family: Sequence[str] | None = None, yaw_mode: Sequence[str] | None = None,
                    reference: Reference | None = None, vehicle: QuadrotorParams | None = None) -> "Flights":
        """Flights from arrays: ``x`` (F, N+1, 13) states, ``u`` (F, N, 4) thrusts (N), step ``dt`` s.

        Names default to ``flight/<i>``, family ``data`` and heading mode ``unknown``; without a
        ``reference`` the flights can be fitted and predicted, not flown in closed loop.

        Raises
        ------
        DataError
            Shapes that do not fit together, or ``dt`` not > 0.
        """
        x, u = np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64)
        if x.ndim != 3 or u.ndim != 3 or x.shape[:2] != (u.shape[0], u.shape[1] + 1) or x.shape[2] != 13:
            raise DataError(f"Flights: expected x (F, N+1, 13) and u (F, N, 4), got {x.shape} and {u.shape}")
        if not (math.isfinite(dt) and dt > 0):
            raise DataError(f"Flights: dt must be > 0 s, got {dt}")
        n = x.shape[0]
        return cls(np.arange(x.shape[1]) * float(dt), x, u, reference,
                   [f"flight/{i}" for i in range(n)] if labels is None else list(labels),
                   ["data"] * n if family is None else list(family),
                   ["unknown"] * n if yaw_mode is None else list(yaw_mode), vehicle)

    @classmethod
    def load(cls, path: str | os.PathLike[str], split: str | None = None) -> "Flights":
        """The flights of a ``simulate/trajectories.npz`` (``split``: only ``"train"`` or ``"test"``).

        Raises
        ------
        ArtifactError
            The file is missing, corrupt, or does not fit :data:`pipeline.schemas.TRAJECTORIES`.
        DataError
            No flight of that split.
        """
        data, _ = load_npz(path, schema=TRAJECTORIES)
        sel = np.flatnonzero(data["split"] == split) if split is not None else np.arange(data["x"].shape[0])
        if sel.size == 0:
            raise DataError(f"{path}: no {split} flights")
        n = data["labels"].shape[0]
        # Files written before the envelope's families carry no family / heading columns.
        family, yaw_mode = data.get("family", np.full(n, "helix")), data.get("yaw_mode", np.full(n, "zero"))
        vehicle = vehicle_from_params(json.loads(str(data["params"])))
        reference = Reference(data["t"], *(data[k][sel] for k in ("x_ref", "acc_ref", "jerk_ref", "u_ref")))
        return cls(data["t"], data["x"][sel], data["u"][sel], reference, [str(s) for s in data["labels"][sel]],
                   [str(s) for s in family[sel]], [str(s) for s in yaw_mode[sel]], vehicle)


def vehicle_from_params(params: Mapping[str, Any]) -> QuadrotorParams:
    """The vehicle of a ``params`` JSON (``simulate/trajectories.npz``, a model file): its
    :class:`~pipeline.dynamics.QuadrotorParams` fields, the others ignored."""
    values = {f.name: params[f.name] for f in fields(QuadrotorParams) if f.name in params}
    if "inertia" in values:
        values["inertia"] = tuple(float(v) for v in values["inertia"])
    return QuadrotorParams(**values)


@dataclass
class EvaluationResult:
    """Everything :func:`evaluate` computed; rows are JSON/CSV-ready dicts.

    Attributes
    ----------
    nrmse_rows
        Table II over all held-out flights per horizon: ``horizon, group, mean, std, paper_mean,
        paper_std, ci_low, ci_high, rms_error`` (RMS over the windows of the absolute error),
        ``signal_rms`` (median over windows of the true signal's RMS), ``unit, inflated, n_flights,
        n_windows``.
    scoped_rows
        ``"family"``, ``"yaw_mode"``, ``"case"`` -> the same rows per family, per heading mode and
        per (family, heading mode) (with the scope's column).
    windows
        ``traj``, ``start``, ``horizon`` (W,) of every prediction window.
    predictions
        Horizon -> ``(x_pred, x_true, traj, start)`` of its windows.
    curve_steps, curve
        Steps 1..max_horizon and group -> (W, max_horizon) NRMSE of the curve's windows.
    closed_loop_reference
        The references flown in closed loop (cut to ``closed_loop_duration``).
    flown, notes
        Controller -> per flight ``(x, u)`` or ``None`` (diverged), and its divergence message.
    partial
        Controller -> per flight ``(x, u)``, a diverged flight's up to its divergence (for figures
        and recordings; scores use ``flown``).
    closed_loop_rows, closed_loop_scoped_rows
        Tracking RMS per controller and group, overall and per ``family`` / ``yaw_mode``.
    hover_rows
        Hover recovery per controller (:func:`hover_recovery`).
    """

    nrmse_rows: list[dict[str, Any]]
    scoped_rows: dict[str, list[dict[str, Any]]]
    windows: dict[str, NDArray[np.int64]]
    predictions: dict[int, tuple[Array, Array, NDArray[np.int64], NDArray[np.int64]]]
    curve_steps: NDArray[np.int64]
    curve: dict[str, Array]
    closed_loop_reference: Reference
    flown: dict[str, list[tuple[Array, Array] | None]]
    notes: dict[str, list[str]]
    partial: dict[str, list[tuple[Array, Array]]]
    closed_loop_rows: list[dict[str, Any]]
    closed_loop_scoped_rows: dict[str, list[dict[str, Any]]]
    hover_rows: list[dict[str, Any]]


def hover_recovery(
    params: QuadrotorParams, controllers: Mapping[str, Controller], x0: Array, n_steps: int, dt: float,
    success_position: float, success_attitude: float, progress: bool = False, yaw: Array | float = 0.0,
    limits: DivergenceLimits | None = None, reference_params: QuadrotorParams | None = None,
    world: World | None = None, world_seed: Sequence[int] = (),
) -> list[dict[str, Any]]:
    """How often each controller brings the vehicle from ``x0`` back to hover at the origin.

    Parameters
    ----------
    params
        Parameters of the vehicle flown.
    controllers
        Name -> controller, each flown from every initial state.
    x0 : (n, 13) array
        Initial states (offsets from the hover states).
    n_steps, dt
        Flight length in steps of ``dt`` s.
    success_position, success_attitude
        A trial succeeds when, at the end, the position error is at most ``success_position``
        (m) and the attitude error angle at most ``success_attitude`` (rad), without diverging.
    progress
        Show progress bars.
    yaw : float or (n,) array
        Heading of each trial's hover reference, rad.
    limits
        When a trial counts as diverged (:class:`~pipeline.simulation.DivergenceLimits`).
    reference_params
        The vehicle the hover reference's feedforward thrust is computed for, the one the
        controllers believe they fly (default ``params``).
    world, world_seed
        The world flown in (:func:`~pipeline.simulation.simulate`); ``None``: the ideal one.

    Returns
    -------
    list of dict
        Per controller: ``n_trials``, ``n_success``, ``success_rate``, ``n_diverged``, median and
        max final position error (m; NaN when every trial diverged).
    """
    n = x0.shape[0]
    ref = hover_reference(n, n_steps, dt, params if reference_params is None else reference_params, yaw=yaw)
    labels = [f"hover/{i}" for i in range(n)]
    rows = []
    for name, controller in controllers.items():
        flown, _ = simulate_each(params, controller, ref, dt, x0=x0, labels=labels, progress=progress,
                                 limits=limits, world=world, world_seed=world_seed)
        ok = np.array([xu is not None for xu in flown], dtype=bool)
        final = np.array([xu[0][-1] for xu in flown if xu is not None]).reshape(-1, x0.shape[1])
        err = state_error(final, ref.x[ok, -1])
        pos = np.linalg.norm(err[:, 0:3], axis=1)
        # |2 vec(q_err)| = 2 sin(angle / 2): the exact error angle, whatever its size.
        angle = 2.0 * np.arcsin(np.clip(np.linalg.norm(err[:, 6:9], axis=1) / 2.0, 0.0, 1.0))
        success = (pos <= success_position) & (angle <= success_attitude)
        rows.append({
            "controller": name, "n_trials": n, "n_success": int(success.sum()),
            "success_rate": float(success.sum() / n), "n_diverged": n - final.shape[0],
            "median_final_position_error": float(np.median(pos)) if pos.size else float("nan"),
            "max_final_position_error": float(pos.max()) if pos.size else float("nan"),
        })
    return rows


def tracking_errors(flown: list[tuple[Array, Array] | None], reference: Reference,
                    start: int = 0) -> dict[str, dict[str, float]]:
    """Tracking RMS per state group over the flights that did not diverge: mean and max, per group.

    Parameters
    ----------
    flown
        Per flight ``(x (N+1, 13), u)`` or ``None`` (diverged), as :func:`~pipeline.simulation.simulate_each` returns.
    reference
        The references flown.
    start
        First time step scored (to leave the start transient out).
    """
    rms = [rms_error_by_group(xu[0][start:], reference.x[i, start:])
           for i, xu in enumerate(flown) if xu is not None]
    out = {}
    for group in STATE_GROUPS:
        vals = np.array([r[group] for r in rms])
        out[group] = {"rms_mean": float(vals.mean()) if rms else float("nan"),
                      "rms_max": float(vals.max()) if rms else float("nan")}
    return out


def _ci(values: Array, clusters: Array | None, settings: EvaluationSettings, rng: np.random.Generator) -> tuple[float, float]:
    if not np.all(np.isfinite(values)):
        # A window whose prediction blew up (overflow) has an unbounded error; so has the mean,
        # and an interval for it says nothing more.
        return math.inf, math.inf
    return bootstrap_mean_ci(values, clusters, settings.n_bootstrap, settings.confidence, rng)


def _spread(values: Array) -> dict[str, float]:
    """Mean, std, median and the fraction of blown-up (+inf) windows of per-window scores.

    A blown-up window makes the mean and std +inf; the median says how the rest did."""
    blown = ~np.isfinite(values)
    return {"mean": float(values.mean()), "std": math.inf if blown.any() else float(values.std()),
            "median": float(np.median(values)), "blown_up": float(blown.mean())}


def finite_windows(x_pred: Array) -> NDArray[np.int64]:
    """Indices of the prediction windows ``x_pred`` (W, H, d) that stayed finite throughout."""
    return np.flatnonzero(np.isfinite(x_pred).all(axis=tuple(range(1, x_pred.ndim))))


def _scores(x_pred: Array, x_true: Array) -> tuple[dict[str, Array], dict[str, Array]]:
    """Per-window NRMSE and RMS error by group, a blown-up window's +inf (its inf - inf and
    inf / inf are NaN without a warning, then +inf)."""
    with np.errstate(invalid="ignore", over="ignore"):
        return _unbounded(nrmse_by_group(x_pred, x_true)), _unbounded(rms_error_by_group(x_pred, x_true))


def _unbounded(scores: dict[str, Array]) -> dict[str, Array]:
    """Per-window scores with a blown-up (NaN) prediction's entry as +inf, so it counts as the worst."""
    return {k: np.where(np.isnan(v), np.inf, v) for k, v in scores.items()}


def _nrmse_rows(horizon: int, sel: NDArray[np.bool_], nrmse: dict[str, Array], rms: dict[str, Array],
                signal: dict[str, Array], traj: NDArray[np.int64], settings: EvaluationSettings,
                rng: np.random.Generator, scope: dict[str, str]) -> list[dict[str, Any]]:
    """Table II rows of the windows ``sel``: one per group, then the Mean row (paper's rule)."""
    rows = []
    for group in STATE_GROUPS:
        v = nrmse[group][sel]
        low, high = _ci(v, traj[sel], settings, rng)
        # The median window's signal: a few large windows must not hide many tiny denominators.
        sig = float(np.median(signal[group][sel]))
        paper_mean, paper_std = PAPER_NRMSE[group]
        rows.append({"horizon": horizon, **scope, "group": group, **_spread(v),
                     "ci_low": low, "ci_high": high, "paper_mean": paper_mean, "paper_std": paper_std,
                     "rms_error": float(np.sqrt(np.mean(rms[group][sel] ** 2))), "signal_rms": sig,
                     "unit": GROUP_UNITS[group], "inflated": bool(sig < settings.small_signal.get(group, 0.0)),
                     "n_flights": int(np.unique(traj[sel]).size), "n_windows": int(sel.sum())})
    per_window = np.mean([nrmse[g][sel] for g in STATE_GROUPS], axis=0)
    low, high = _ci(per_window, traj[sel], settings, rng)
    paper_mean, paper_std = PAPER_NRMSE[MEAN_ROW]
    rows.append({"horizon": horizon, **scope, "group": MEAN_ROW, **_spread(per_window),
                 "std": float(np.mean([r["std"] for r in rows])), "ci_low": low, "ci_high": high,
                 "paper_mean": paper_mean, "paper_std": paper_std, "rms_error": "", "signal_rms": "", "unit": "",
                 "inflated": any(r["inflated"] for r in rows), "n_flights": rows[0]["n_flights"],
                 "n_windows": int(sel.sum())})
    return rows


def _scopes(flights: Flights) -> dict[str, NDArray[np.str_]]:
    family, yaw = np.asarray(flights.family, dtype=str), np.asarray(flights.yaw_mode, dtype=str)
    return {"family": family, "yaw_mode": yaw, "case": np.char.add(np.char.add(family, "/"), yaw)}


def _tracking_rows(name: str, flown: list[tuple[Array, Array] | None], reference: Reference,
                   members: NDArray[np.bool_], settings: EvaluationSettings, rng: np.random.Generator,
                   scope: dict[str, str]) -> list[dict[str, Any]]:
    idx = [i for i in np.flatnonzero(members) if flown[i] is not None]
    start = int(round(settings.score_after / reference.dt))
    per_flight = [rms_error_by_group(flown[i][0][start:], reference.x[i, start:]) for i in idx]
    rows = []
    for group in STATE_GROUPS:
        vals = np.array([r[group] for r in per_flight])
        low, high = _ci(vals, None, settings, rng) if vals.size else (math.nan, math.nan)
        rows.append({"controller": name, **scope, "group": group,
                     "rms_mean": float(vals.mean()) if vals.size else math.nan,
                     "ci_low": low, "ci_high": high, "rms_max": float(vals.max()) if vals.size else math.nan,
                     "unit": GROUP_UNITS[group], "n_flights": int(members.sum()),
                     "n_diverged": int(members.sum()) - len(idx)})
    return rows


def evaluate(
    A: Array, B: Array, C: Array, lifting: Lifting, flights: Flights, params: QuadrotorParams, dt: float,
    settings: EvaluationSettings, controllers: Mapping[str, ControllerBuilder], seed: int, progress: bool = False,
    bilinear: Bilinear | None = None, limits: DivergenceLimits | None = None, world: World | None = None,
) -> EvaluationResult:
    """The whole evaluation of an identified model and of the controllers on held-out flights.

    Parameters
    ----------
    A, B, C
        Identified model ``z+ = A z + B u``, ``x = C z``; ``lifting`` its observables.
    bilinear
        The model's fitted bilinear input terms (:mod:`pipeline.bilinear`), used by the open-loop
        prediction; ``None`` for a linear model. The controllers see only ``A``, ``B`` (hover).
    flights
        Held-out flights (states, thrusts, references, family and heading labels).
    params
        Vehicle parameters; ``dt`` the step, s.
    settings
        What to compute (validated here against the flights).
    controllers
        Name -> zero-argument builder of a :class:`~pipeline.controllers.Controller`, flown on
        every held-out flight and in every hover trial, in this order.
    seed
        The run's seed; windows, offsets, hover trials and bootstrap draw from their own streams.
    progress
        Progress bars for the simulations.
    limits
        When a closed-loop flight or hover trial counts as diverged.
    world
        The world the closed loop and hover recovery are flown in (every controller meets the same
        wind and sensor errors on a flight); ``None``: the ideal one. ``flights.x`` are the true
        states: predictions start from and are scored against them.

    Returns
    -------
    EvaluationResult
    """
    n_steps = flights.u.shape[1]
    settings.validate(n_steps, dt)
    stream = lambda k: np.random.default_rng([int(seed), 5, k])  # noqa: E731
    boot = stream(_BOOTSTRAP_STREAM)
    ids = np.arange(flights.x.shape[0])
    scopes = _scopes(flights)

    # Open loop: every flight gets the same number of windows at each horizon.
    win_rng = stream(_WINDOW_STREAM)
    parts, predictions, nrmse_rows = [], {}, []
    scoped: dict[str, list[dict[str, Any]]] = {k: [] for k in scopes}
    for h in (int(h) for h in settings.horizons):
        traj, start = sample_windows_per_flight(win_rng, ids, n_steps, h, settings.windows_per_flight)
        parts.append((traj, start, np.full(traj.shape, h)))
        x_pred, x_true = predict_windows(A, B, C, lifting, flights.x, flights.u, traj, start, h,
                                         settings.relift_steps, bilinear)
        predictions[h] = (x_pred, x_true, traj, start)
        nrmse, rms = _scores(x_pred, x_true)
        signal = signal_rms_by_group(x_true)
        everything = np.ones(traj.shape, dtype=bool)
        nrmse_rows += _nrmse_rows(h, everything, nrmse, rms, signal, traj, settings, boot, {})
        for key, names in scopes.items():
            for value in dict.fromkeys(names.tolist()):
                scoped[key] += _nrmse_rows(h, names[traj] == value, nrmse, rms, signal, traj, settings, boot,
                                           {key: value})
    windows = dict(zip(("traj", "start", "horizon"), (np.concatenate(a) for a in zip(*parts))))

    # How far the model is useful: NRMSE against horizon, one window per flight.
    c_traj, c_start = sample_windows_per_flight(stream(_CURVE_STREAM), ids, n_steps, settings.max_horizon, 1)
    x_pred, x_true = predict_windows(A, B, C, lifting, flights.x, flights.u, c_traj, c_start, settings.max_horizon,
                                     settings.relift_steps, bilinear)
    with np.errstate(invalid="ignore", over="ignore"):  # blown-up windows: see _scores
        curve = nrmse_by_horizon(x_pred, x_true)

    # Closed loop on every held-out reference, from random initial errors.
    n_cl = int(round(settings.closed_loop_duration / dt))
    ref = flights.reference
    reference = Reference(ref.t[: n_cl + 1], *(a[:, : n_cl + 1] for a in (ref.x, ref.acc, ref.jerk, ref.u)),
                          describe=ref.describe)
    x0 = perturb(reference.x[:, 0], settings.closed_loop_offset.sample(stream(_OFFSET_STREAM), len(ids)))
    labels = [str(s) for s in flights.labels]
    flown, partial, notes, cl_rows = {}, {}, {}, []
    cl_scoped: dict[str, list[dict[str, Any]]] = {k: [] for k in ("family", "yaw_mode")}
    for name, build in controllers.items():
        partial[name], notes[name] = simulate_each(params, build(), reference, dt, x0=x0, labels=labels,
                                                   progress=progress, limits=limits, partial=True, world=world,
                                                   world_seed=(int(seed), 5, _WORLD_STREAM))
        flown[name] = [None if note else xu for xu, note in zip(partial[name], notes[name])]
        cl_rows += _tracking_rows(name, flown[name], reference, np.ones(len(ids), dtype=bool), settings, boot, {})
        for key in cl_scoped:
            for value in dict.fromkeys(scopes[key].tolist()):
                cl_scoped[key] += _tracking_rows(name, flown[name], reference, scopes[key] == value, settings,
                                                 boot, {key: value})

    # Hover recovery from random offsets, at a random heading.
    hover_rng = stream(_HOVER_STREAM)
    n_hover = settings.hover_trials
    yaw = hover_rng.uniform(-np.pi, np.pi, size=n_hover) if settings.hover_random_heading else np.zeros(n_hover)
    hover_x0 = perturb(hover_reference(n_hover, 0, dt, params, yaw=yaw).x[:, 0],
                       settings.hover_offset.sample(hover_rng, n_hover))
    hover_rows = hover_recovery(params, {name: build() for name, build in controllers.items()}, hover_x0,
                                int(round(settings.hover_duration / dt)), dt, settings.success_position,
                                settings.success_attitude, progress, yaw=yaw, limits=limits, world=world,
                                world_seed=(int(seed), 5, _WORLD_STREAM))
    return EvaluationResult(
        nrmse_rows=nrmse_rows, scoped_rows=scoped, windows=windows, predictions=predictions,
        curve_steps=np.arange(1, settings.max_horizon + 1), curve=curve, closed_loop_reference=reference,
        flown=flown, notes=notes, partial=partial, closed_loop_rows=cl_rows, closed_loop_scoped_rows=cl_scoped,
        hover_rows=hover_rows,
    )


def leave_one_family_out(
    fit: Callable[[NDArray[np.bool_]], tuple[Array, Array, Array, Lifting, Bilinear | None]], x: Array, u: Array,
    family: NDArray[np.str_], train: NDArray[np.bool_], test: NDArray[np.bool_], settings: EvaluationSettings,
    seed: int,
) -> list[dict[str, Any]]:
    """Out-of-family generalisation: fit without one family, score on that family's held-out flights.

    Parameters
    ----------
    fit
        Training-flight mask (K,) -> ``(A, B, C, lifting, bilinear)`` fitted on those flights.
    x, u
        (K, N+1, 13) states and (K, N, 4) thrusts of every flight.
    family
        (K,) family name of each flight.
    train, test
        (K,) masks of the training and held-out flights.
    settings
        Horizons, windows per flight, bootstrap (:class:`EvaluationSettings`).
    seed
        The run's seed (windows and bootstrap streams as in :func:`evaluate`).

    Returns
    -------
    list of dict
        Per left-out family, horizon and group (and the Mean row): ``left_out_mean`` and its CI,
        ``in_distribution_mean`` (the model fitted on every family, same windows), their
        ``ratio``, ``n_train_flights`` (without the family) and ``n_flights`` (scored).
    """
    n_steps = u.shape[1]
    everything = fit(train)
    boot = np.random.default_rng([int(seed), 5, _BOOTSTRAP_STREAM])
    rows = []
    for left in dict.fromkeys(family[train].tolist()):
        scored = np.flatnonzero(test & (family == left))
        if scored.size == 0:
            continue
        without = fit(train & (family != left))
        win_rng = np.random.default_rng([int(seed), 5, _WINDOW_STREAM])
        for h in (int(h) for h in settings.horizons):
            traj, start = sample_windows_per_flight(win_rng, scored, n_steps, h, settings.windows_per_flight)
            scores = {}
            for name, (A, B, C, lifting, bilinear) in (("left_out", without), ("in_distribution", everything)):
                x_pred, x_true = predict_windows(A, B, C, lifting, x, u, traj, start, h, settings.relift_steps,
                                                 bilinear)
                nrmse = _scores(x_pred, x_true)[0]
                scores[name] = {**nrmse, MEAN_ROW: np.mean([nrmse[g] for g in STATE_GROUPS], axis=0)}
            for group in (*STATE_GROUPS, MEAN_ROW):
                out, ind = scores["left_out"][group], scores["in_distribution"][group]
                low, high = _ci(out, traj, settings, boot)
                rows.append({"left_out": left, "horizon": h, "group": group, "left_out_mean": float(out.mean()),
                             "left_out_ci_low": low, "left_out_ci_high": high,
                             "in_distribution_mean": float(ind.mean()), "ratio": float(out.mean() / ind.mean()),
                             "n_train_flights": int((train & (family != left)).sum()),
                             "n_flights": int(scored.size)})
    return rows
