"""State and disturbance estimators: what a controller acts on instead of the raw measurement.

An estimator option (``conf/estimator/<name>.yaml``) is a mapping ``{<name>: {type: <type>,
...parameters}}`` like a controller option; a controller option names the estimator it flies
with (``estimator: <name>``, default ``none``). :class:`Estimated` wraps the controller: each step
it hands the measurement to the estimator and the estimate (and, to an offset-free controller,
the disturbance estimate) to the controller, so the simulator needs nothing estimator-specific.

Built in:

- ``none`` (:class:`RawMeasurement`): the measurement itself.
- ``kalman`` (:class:`DisturbanceKalman`): a steady-state Kalman filter on the controllers'
  identified model with a constant disturbance as augmented state (offset-free estimation after
  Muske and Badgwell 2002; Pannocchia and Rawlings 2003). The disturbance
  (:data:`~pipeline.lqr_control.DISTURBANCE_CHANNELS`, each a random walk) is an acceleration of
  the centre of mass (world frame, m/s^2: wind, drag, a payload, a weak motor's lost thrust), an
  angular acceleration (body frame, rad/s^2: a weak motor's torque) and the model's error in its
  kinematic rows (a velocity and a rate), as many as measured error components. The filter runs in the 12-dimensional error coordinates of
  :func:`pipeline.lqr_control.state_error` (attitude as a body-frame rotation vector, so the
  quaternion stays a unit quaternion), in the heading frame of the current reference, where the
  model is identified; the gain solves the filter DARE of the model's hover linearisation.

Noise covariances (``covariance: residuals``, the default) come from the one-step residuals
``e_k`` of the model on the training records (:func:`residual_covariances`): with white
measurement noise ``V`` and process noise ``W``, ``e_k = w_k + v_{k+1} - F v_k``, so the lag-one
covariance ``E[e_{k+1} e_k^T] = -F V`` gives ``V`` and the lag-zero one ``W = E[e e^T] - V - F V F^T``
(the simplest case of autocovariance least squares, Odelson, Rajamani and Rawlings 2006).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from pipeline.control_design import PHYSICAL_DIM, pbh_report
from pipeline.controller_registry import RESERVED_KEYS, ControllerContext
from pipeline.controllers import Controller
from pipeline.errors import ConfigError, ModelError
from pipeline.lqr_control import (DISTURBANCE_CHANNELS, align_quaternions, disturbance_matrix, lifting_jacobian_at_hover,
                                  linearize_at_hover, perturb, rotate_disturbance, state_error)
from pipeline.observables import _heading_twist, _yaw_rotation, from_frame, to_frame
from pipeline.state import INPUT_DIM, STATE_DIM
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

#: Modules whose estimators register themselves on import.
BUILTIN_MODULES: tuple[str, ...] = ("pipeline.estimation",)
#: The estimator a controller option without an ``estimator`` key flies with.
DEFAULT_ESTIMATOR = "none"
#: Noise groups of the error state, in :func:`~pipeline.lqr_control.state_error` order.
ERROR_GROUPS: tuple[str, ...] = ("position", "velocity", "attitude", "angular_velocity")
COVARIANCE_SOURCES: tuple[str, ...] = ("residuals", "config")
#: Smallest variance an identified covariance keeps (a noise-free record identifies zero).
VARIANCE_FLOOR = 1e-12


class Estimator(Protocol):
    """What :class:`Estimated` drives, once per control step."""

    def reset(self, n_vehicles: int) -> None:
        """Forget every estimate, for a new batch of ``n_vehicles`` flights."""

    def update(self, y: Array, ref: ReferenceSample) -> Array:
        """Estimated states (K, 13) from the measurements ``y`` (K, 13) at this step."""

    def applied(self, u: Array) -> None:
        """The thrusts (K, 4), N, commanded at this step (the model's input at the next update)."""

    @property
    def disturbance(self) -> Array | None:
        """Current disturbance estimate (K, 12) (:data:`~pipeline.lqr_control.DISTURBANCE_CHANNELS`), or None."""


@dataclass(frozen=True)
class EstimatorContext:
    """What an estimator builder may use besides its parameters.

    Attributes
    ----------
    controller
        The controllers' context (vehicle, control period, identified model and design).
    records
        Training records ``(x (K, N+1, 13) as measured, u (K, N, 4) N)``, or None.
    records_at_rotors
        Whether the records' ``u`` are the thrusts the rotors gave (after latency and lag) rather
        than the commands sent.
    """

    controller: ControllerContext
    records: tuple[Array, Array] | None = None
    records_at_rotors: bool = False


Builder = Callable[[Mapping[str, Any], EstimatorContext], Estimator]
Check = Callable[[Mapping[str, Any]], None]


@dataclass(frozen=True)
class _Entry:
    build: Builder
    check: Check


_REGISTRY: dict[str, _Entry] = {}


def register(type_name: str, check: Check) -> Callable[[Builder], Builder]:
    """Decorator: register ``builder`` as estimator type ``type_name`` with its ``check(cfg)``."""

    def decorate(builder: Builder) -> Builder:
        if type_name in _REGISTRY:
            raise ValueError(f"estimator type {type_name!r} is registered twice")
        _REGISTRY[type_name] = _Entry(builder, check)
        return builder

    return decorate


def estimator_types() -> tuple[str, ...]:
    """Names of every registered estimator type (after importing the built-in modules)."""
    for module in BUILTIN_MODULES:
        importlib.import_module(module)
    return tuple(sorted(_REGISTRY))


def _split(name: str, option: Any) -> tuple[_Entry, dict[str, Any]]:
    key = f"estimator.{name}"
    if not isinstance(option, Mapping) or "type" not in option:
        raise ConfigError(key, "must be a mapping with a 'type' key naming an estimator type")
    if option.get("module") is not None:
        try:
            importlib.import_module(str(option["module"]))
        except ImportError as exc:
            raise ConfigError(f"{key}.module", f"cannot import {option['module']!r} ({exc})") from exc
    types = estimator_types()
    if option["type"] not in _REGISTRY:
        raise ConfigError(f"{key}.type", f"unknown estimator type {option['type']!r}; valid: " + ", ".join(types))
    return _REGISTRY[option["type"]], {k: v for k, v in option.items() if k not in RESERVED_KEYS}


def _chosen(controllers: Mapping[str, Mapping[str, Any]], estimators: Mapping[str, Any]) -> dict[str, str]:
    """Controller name -> the estimator option it names (checked to exist)."""
    out = {}
    for name, option in controllers.items():
        choice = option.get("estimator", DEFAULT_ESTIMATOR) if isinstance(option, Mapping) else DEFAULT_ESTIMATOR
        if not isinstance(choice, str) or choice not in estimators:
            raise ConfigError(f"controller.{name}.estimator", f"unknown estimator {choice!r}; configured: "
                              + (", ".join(estimators) or "none (add one, e.g. estimator=[none,kalman])"))
        out[name] = choice
    return out


def check_estimators(estimators: Mapping[str, Any], controllers: Mapping[str, Mapping[str, Any]]) -> None:
    """Validate every estimator option and each controller's choice, without data.

    Raises
    ------
    ConfigError
        Keyed ``estimator.<name>.<parameter>`` (unknown type, unknown or out-of-range parameter)
        or ``controller.<name>.estimator`` (names no configured estimator).
    """
    for name, option in estimators.items():
        entry, cfg = _split(name, option)
        try:
            entry.check(cfg)
        except ConfigError as err:
            raise err.prefixed(f"estimator.{name}") from err
        except TypeError as err:
            raise ConfigError(f"estimator.{name}", str(err)) from err
    _chosen(controllers, estimators)


def with_estimators(builders: Mapping[str, Callable[[], Controller]], controllers: Mapping[str, Mapping[str, Any]],
                    estimators: Mapping[str, Any], ctx: EstimatorContext) -> dict[str, Callable[[], Controller]]:
    """The controller builders, each wrapped with the estimator its option names.

    A controller on the ``none`` estimator type is returned unwrapped (it sees the measurement,
    as without estimators). Each estimator option is built once (its gain and covariances) and
    copied per controller built.
    """
    check_estimators(estimators, controllers)
    chosen = _chosen(controllers, estimators)
    made: dict[str, Callable[[], Estimator]] = {}
    out: dict[str, Callable[[], Controller]] = {}
    for name, build in builders.items():
        est_name = chosen[name]
        entry, cfg = _split(est_name, estimators[est_name])
        if entry.build is _build_none:
            out[name] = build
            continue
        if est_name not in made:
            made[est_name] = _factory(entry, cfg, ctx, est_name)
        out[name] = (lambda b=build, e=made[est_name]: Estimated(b(), e()))
    return out


def _factory(entry: _Entry, cfg: Mapping[str, Any], ctx: EstimatorContext, name: str) -> Callable[[], Estimator]:
    try:
        prototype = entry.build(cfg, ctx)
    except ConfigError as err:
        raise err.prefixed(f"estimator.{name}") from err
    fresh = getattr(prototype, "fresh", None)
    return (lambda: fresh()) if fresh is not None else (lambda: entry.build(cfg, ctx))


class Estimated:
    """A controller flown on an estimator's estimate (follows :class:`~pipeline.controllers.Controller`).

    Each call: ``x_hat = estimator.update(y, ref)``; a controller with ``set_disturbance``
    (the offset-free Koopman controllers) gets the disturbance estimate; ``u = controller(x_hat,
    ref)``; the estimator is told ``u``. ``preview`` and ``freeze`` are forwarded.
    """

    def __init__(self, controller: Controller, estimator: Estimator) -> None:
        self.controller = controller
        self.estimator = estimator

    def reset(self, n_vehicles: int) -> None:
        self.controller.reset(n_vehicles)
        self.estimator.reset(n_vehicles)

    def preview(self, reference: Reference) -> None:
        preview = getattr(self.controller, "preview", None)
        if preview is not None:
            preview(reference)

    def freeze(self, frozen: NDArray[np.bool_]) -> None:
        hook = getattr(self.controller, "freeze", None)
        if hook is not None:
            hook(frozen)

    @property
    def stats(self) -> Any:
        """The wrapped controller's solver statistics (AttributeError when it keeps none)."""
        return self.controller.stats  # type: ignore[attr-defined]

    def __call__(self, y: Array, ref: ReferenceSample) -> Array:
        x_hat = self.estimator.update(y, ref)
        set_disturbance = getattr(self.controller, "set_disturbance", None)
        if set_disturbance is not None:
            set_disturbance(self.estimator.disturbance)
        u = self.controller(x_hat, ref)
        self.estimator.applied(u)
        return u


class RawMeasurement:
    """The ``none`` estimator: the measurement as the estimate, no disturbance."""

    disturbance = None

    def reset(self, n_vehicles: int) -> None:
        """Nothing to forget."""

    def update(self, y: Array, ref: ReferenceSample) -> Array:
        return y

    def applied(self, u: Array) -> None:
        """Not used."""


def _no_parameters(cfg: Mapping[str, Any]) -> None:
    if cfg:
        raise ConfigError(sorted(cfg)[0], "unknown parameter (this estimator type takes none)")


@register("none", check=_no_parameters)
def _build_none(cfg: Mapping[str, Any], ctx: EstimatorContext) -> RawMeasurement:
    return RawMeasurement()


# --------------------------------------------------------------------------------------------
# the Kalman filter with a disturbance state
# --------------------------------------------------------------------------------------------

def model_step(lifting: Any, A: Array, B: Array, C: Array, unit_quaternion: bool = True,
               B_d: Array | None = None) -> Callable[..., Array]:
    """One step of the identified model on physical states: ``f(x (K, 13), u (K, 4), anchor (K, 13), d=None)``.

    ``x`` is lifted in the frame of ``anchor`` (a heading-frame model's frame), advanced by
    ``z+ = A z + B u (+ B_d d)``, read back with ``C`` and returned in the world frame; with
    ``unit_quaternion`` its quaternion is normalised (a vehicle's is unit, a linear model's
    prediction is not quite). ``d`` (K, n_d) is a disturbance in the anchor's frame.
    """
    def step(x: Array, u: Array, anchor: Array, d: Array | None = None) -> Array:
        z = lifting.lift(align_quaternions(x, anchor), anchor)
        z_next = z @ A.T + u @ B.T
        if d is not None:
            z_next += d @ B_d.T
        nxt = lifting.to_world(z_next @ C.T, anchor)
        if unit_quaternion:
            nxt[:, 6:10] /= np.linalg.norm(nxt[:, 6:10], axis=1, keepdims=True)
        return nxt
    return step


def lagged_thrust(u: Array, lag: float) -> Array:
    """Mean rotor thrust over each step (K, N, 4) of commands ``u`` (K, N, 4) through a first-order
    lag of per-step gain ``lag = 1 - exp(-dt / tau)`` from rest at the first command (``lag`` 0: ``u``)."""
    if lag == 0.0:
        return u
    out = np.empty_like(u)
    thrust = u[:, 0].copy()
    for k in range(u.shape[1]):
        nxt = thrust + lag * (u[:, k] - thrust)
        out[:, k] = 0.5 * (thrust + nxt)
        thrust = nxt
    return out


def residual_covariances(records: tuple[Array, Array], step: Callable[[Array, Array, Array], Array],
                         F: Array, delay: int = 0, lag: float = 0.0,
                         fallback: tuple[Array, Array] | None = None) -> tuple[Array, Array]:
    """Diagonal process and measurement noise covariances ``(W, V)`` (12, 12) from one-step residuals.

    ``e_k = state_error(y_{k+1}, f(y_k, u_{k-delay}))`` over the training records (each flight's
    mean removed; commands through the rotors' lag, :func:`lagged_thrust`). With white noise
    ``e_k = w_k + v_{k+1} - F v_k``: ``E[e_{k+1} e_k^T] = -F V``, ``E[e_k e_k^T] = W + V + F V F^T``.
    Diagonals only. Where an estimate is not positive (a noise-free record; or a model error
    correlated from step to step, which hides the measurement noise's negative lag-one
    signature), the ``fallback`` variances (12,) ``(W, V)`` are taken, else :data:`VARIANCE_FLOOR`.

    Parameters
    ----------
    records
        ``(y (K, N+1, 13), u (K, N, 4))`` as measured / commanded.
    step
        :func:`model_step` of the model.
    F : (12, 12)
        The model's hover linearisation in error coordinates.
    delay
        Steps between a command and its effect.
    lag
        Per-step gain of the rotors' first-order lag (0: none).
    fallback
        Variances (12,) of ``W`` and ``V`` where the data identify none.
    """
    y, u = records
    if y.ndim != 3 or y.shape[-1] != STATE_DIM or u.shape[:2] != (y.shape[0], y.shape[1] - 1):
        raise ValueError(f"records: expected y (K, N+1, 13) and u (K, N, 4), got {y.shape} and {u.shape}")
    K, n = y.shape[0], y.shape[1] - 1 - delay
    if n < 3:
        raise ModelError(f"too few steps ({n}) in the training records to identify noise covariances")
    prev, nxt = y[:, delay:-1].reshape(-1, STATE_DIM), y[:, delay + 1:].reshape(-1, STATE_DIM)
    cmd = lagged_thrust(u, lag)[:, :u.shape[1] - delay].reshape(-1, INPUT_DIM)
    e = state_error(to_frame(nxt, prev), to_frame(step(prev, cmd, prev), prev)).reshape(K, n, PHYSICAL_DIM)
    e = e - e.mean(axis=1, keepdims=True)
    g0 = np.einsum("kni,knj->ij", e, e) / (K * n)
    g1 = np.einsum("kni,knj->ij", e[:, 1:], e[:, :-1]) / (K * (n - 1))
    floor_w, floor_v = (np.full(PHYSICAL_DIM, VARIANCE_FLOOR),) * 2 if fallback is None else fallback
    v = np.diag(-np.linalg.solve(F, g1))
    v = np.where(v > VARIANCE_FLOOR, v, floor_v)
    V = np.diag(v)
    w = np.diag(g0 - V - F @ V @ F.T)
    return np.diag(np.where(w > VARIANCE_FLOOR, w, floor_w)), V


def kalman_gain(F: Array, H: Array, W: Array, V: Array) -> tuple[Array, Array]:
    """Steady-state Kalman gain ``L`` and prior covariance ``P`` of ``x+ = F x + w``, ``y = H x + v``.

    ``P`` solves the filter DARE ``P = F P F^T - F P H^T (H P H^T + V)^-1 H P F^T + W``;
    ``L = P H^T (H P H^T + V)^-1`` updates the prior with the innovation,
    ``x = x_prior + L (y - H x_prior)`` (:func:`control.dlqe` returns the predictor gain ``F L``).
    """
    P = scipy.linalg.solve_discrete_are(F.T, H.T, W, V)
    P = 0.5 * (P + P.T)
    L = np.linalg.solve(H @ P @ H.T + V, H @ P).T
    return L, P


def check_detectable(F: Array, H: Array, W: Array, tol: float = 1e-9) -> None:
    """Raise ModelError (one line, naming the modes) unless ``(F, H)`` is detectable and ``(F, W^(1/2))``
    stabilisable: what a stabilising filter DARE solution needs."""
    modes = pbh_report(F, np.sqrt(np.maximum(W, 0.0)), H, tol=tol, unstable_only=True)
    blind = [md for md in modes if not md.observable]
    if blind:
        raise ModelError("the model with its disturbance states is not detectable from the measurement: modes "
                         + "; ".join(md.describe("observability") for md in blind))
    still = [md for md in modes if not md.controllable]
    if still:
        raise ModelError("the filter's process noise does not reach the modes "
                         + "; ".join(md.describe("controllability") for md in still)
                         + " (give every disturbance channel a positive std)")


def _group_diag(key: str, stds: Any) -> Array:
    """Variances (12,) of the four error groups from ``{group: std}`` (0 counts as :data:`VARIANCE_FLOOR`)."""
    if not isinstance(stds, Mapping):
        raise ConfigError(key, f"must be a mapping of {', '.join(ERROR_GROUPS)} to standard deviations")
    unknown = sorted(set(stds) - set(ERROR_GROUPS))
    if unknown:
        raise ConfigError(f"{key}.{unknown[0]}", f"unknown group; valid: {', '.join(ERROR_GROUPS)}")
    out = []
    for g in ERROR_GROUPS:
        if g not in stds:
            raise ConfigError(f"{key}.{g}", "missing")
        v = stds[g]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"{key}.{g}", f"must be a finite number >= 0, got {v!r}")
        out += [max(float(v) ** 2, VARIANCE_FLOOR)] * 3
    return np.array(out)


@dataclass(frozen=True)
class KalmanSettings:
    """Parameters of :class:`DisturbanceKalman` (config group ``estimator``, ``type: kalman``).

    Attributes
    ----------
    covariance
        ``residuals``: ``W`` and ``V`` identified from the training records
        (:func:`residual_covariances`); ``config``: from ``process_std`` and ``measurement_std``.
    measurement_std, process_std
        Per error group (position m, velocity m/s, attitude rad, angular velocity rad/s): the
        measurement noise and the model's one-step error (``covariance: config``; with
        ``residuals``, what is taken where the records identify no positive variance).
    disturbance_std
        Random-walk std of each disturbance channel per sqrt(s) (``force``: m/s^2/sqrt(s),
        ``torque``: rad/s^2/sqrt(s), ``position``: m/s/sqrt(s), ``attitude``: rad/s/sqrt(s));
        how fast the disturbance estimate follows. 0 leaves a channel out of the filter.
    input_delay
        Steps between a command and its effect on the vehicle (actuator latency): the model is
        driven with the command that many steps old, and the controller is handed the estimate
        carried that many steps ahead through the commands already sent.
    motor_time_constant
        First-order lag (s) of the rotors' thrust behind the command; the model is driven with
        the lagged thrust (the identified model takes it as applied at once). 0: no lag.
    """

    covariance: str = "residuals"
    measurement_std: dict[str, float] = field(default_factory=lambda: {
        "position": 0.005, "velocity": 0.01, "attitude": 0.005, "angular_velocity": 0.01})
    process_std: dict[str, float] = field(default_factory=lambda: {
        "position": 1e-5, "velocity": 1e-3, "attitude": 1e-5, "angular_velocity": 1e-2})
    disturbance_std: dict[str, float] = field(default_factory=lambda: {
        "force": 0.7, "torque": 1.5, "position": 0.01, "attitude": 0.01})
    input_delay: int = 0
    motor_time_constant: float = 0.0

    def validate(self) -> None:
        """Raise ConfigError (key = field, ``field.group``) for an unknown or out-of-range value."""
        if self.covariance not in COVARIANCE_SOURCES:
            raise ConfigError("covariance", f"unknown value {self.covariance!r}; valid: " + ", ".join(COVARIANCE_SOURCES))
        _group_diag("measurement_std", self.measurement_std)
        _group_diag("process_std", self.process_std)
        if not isinstance(self.disturbance_std, Mapping):
            raise ConfigError("disturbance_std", f"must be a mapping of {', '.join(DISTURBANCE_CHANNELS)} to stds")
        for ch, v in self.disturbance_std.items():
            if ch not in DISTURBANCE_CHANNELS:
                raise ConfigError(f"disturbance_std.{ch}", f"unknown channel; valid: {', '.join(DISTURBANCE_CHANNELS)}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"disturbance_std.{ch}", f"must be a finite number >= 0, got {v!r}")
        d = self.input_delay
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ConfigError("input_delay", f"must be an integer >= 0, got {d!r}")
        tau = self.motor_time_constant
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau < 0:
            raise ConfigError("motor_time_constant", f"must be a finite number >= 0 s, got {tau!r}")

    @property
    def channels(self) -> tuple[str, ...]:
        """The disturbance channels in the filter (std > 0), in :data:`DISTURBANCE_CHANNELS` order."""
        return tuple(ch for ch in DISTURBANCE_CHANNELS if self.disturbance_std.get(ch, 0.0) > 0)


class DisturbanceKalman:
    """Steady-state Kalman filter with a constant-disturbance augmented state (see module docstring).

    Filter state per vehicle: the world-frame state estimate (13,) and the disturbance
    ``d`` (12,) over :data:`~pipeline.lqr_control.DISTURBANCE_CHANNELS` (channels left out stay zero). Each update, in the heading frame of
    the current reference: predict with the identified model from the last estimate and the
    command ``input_delay`` steps old, plus the disturbance through :func:`disturbance_matrix`;
    correct with ``L`` times the innovation ``state_error(y, x_prior)`` (12,); hand the controller
    the estimate carried ``input_delay`` steps ahead through the commands sent but not yet
    applied. The commands reach the model through the rotors' first-order lag
    (``motor_time_constant``). The first update of a flight takes the measurement and a zero disturbance.

    Parameters
    ----------
    step
        :func:`model_step` of the controllers' model.
    dt
        Control period, s.
    F, G : (12, 12), (12, 4)
        The model's hover linearisation (error coordinates).
    W, V : (12, 12)
        Process and measurement noise covariances.
    settings
        :class:`KalmanSettings`.
    """

    def __init__(self, step: Callable[[Array, Array, Array], Array], dt: float, F: Array, W: Array, V: Array,
                 settings: KalmanSettings) -> None:
        self.step, self.dt, self.settings = step, float(dt), settings
        tau = float(settings.motor_time_constant)
        self._lag = 0.0 if tau == 0 else 1.0 - math.exp(-self.dt / tau)
        self.W, self.V = W, V
        chans = settings.channels
        self.E = disturbance_matrix(self.dt, chans)
        nd = self.E.shape[1]
        self._columns = np.concatenate([np.arange(3) + 3 * DISTURBANCE_CHANNELS.index(c) for c in chans]).astype(int) \
            if chans else np.zeros(0, dtype=int)
        self.F_aug = np.block([[F, self.E], [np.zeros((nd, PHYSICAL_DIM)), np.eye(nd)]])
        self.H_aug = np.hstack([np.eye(PHYSICAL_DIM), np.zeros((PHYSICAL_DIM, nd))])
        walk = np.concatenate([[settings.disturbance_std[c] ** 2 * self.dt] * 3 for c in chans]) if chans else []
        self.W_aug = scipy.linalg.block_diag(W, np.diag(walk)) if nd else W
        check_detectable(self.F_aug, self.H_aug, self.W_aug)
        self.L, self.P = kalman_gain(self.F_aug, self.H_aug, self.W_aug, V)
        self.reset(0)

    def fresh(self) -> "DisturbanceKalman":
        """A new filter with this one's gain and no estimate (the DARE solved once)."""
        other = object.__new__(DisturbanceKalman)
        other.__dict__.update({k: v for k, v in self.__dict__.items() if not k.startswith("_x")})
        other.reset(0)
        return other

    def reset(self, n_vehicles: int) -> None:
        self._x: Array | None = None
        self._d = np.zeros((n_vehicles, len(DISTURBANCE_CHANNELS) * 3))
        self._u: list[Array] = []
        self._anchor: Array | None = None
        self._thrust: Array | None = None

    @property
    def disturbance(self) -> Array:
        """Disturbance estimate (K, 12) over :data:`~pipeline.lqr_control.DISTURBANCE_CHANNELS`."""
        return self._d

    def applied(self, u: Array) -> None:
        self._u.append(np.array(u, dtype=np.float64))
        del self._u[:-(self.settings.input_delay + 1)]

    def _rotor(self, thrust: Array | None, command: Array) -> tuple[Array, Array]:
        """The rotors' thrust after one step towards ``command`` from ``thrust`` (None: at it) and the
        mean thrust over the step (first-order lag ``motor_time_constant``; none when 0)."""
        if self._lag == 0.0 or thrust is None:
            return command, command
        nxt = thrust + self._lag * (command - thrust)
        return nxt, 0.5 * (thrust + nxt)

    def update(self, y: Array, ref: ReferenceSample) -> Array:
        anchor = ref.x
        if self._x is None:
            self._x, self._anchor = np.array(y, dtype=np.float64), anchor
            return self._ahead(anchor)
        cmd = self._u[0] if len(self._u) == self.settings.input_delay + 1 else self._u[-1]
        self._thrust, mean = self._rotor(self._thrust, cmd)
        # The model from the last estimate in the last step's frame, the disturbance turned into it
        # (world-frame channels) and entering through the lifted B_d, as the targets assume.
        d_prev = rotate_disturbance(self._d, _yaw_rotation(_heading_twist(self._anchor)), to_world=False)
        prior = self.step(self._x, mean, self._anchor, d_prev)
        rot = _yaw_rotation(_heading_twist(anchor))  # frame -> world, (K, 3, 3)
        prior_f = to_frame(prior, anchor)
        corr = state_error(to_frame(y, anchor), prior_f) @ self.L.T
        est_f = perturb(prior_f, corr[:, :PHYSICAL_DIM])
        d_frame = rotate_disturbance(self._d, rot, to_world=False)
        d_frame[:, self._columns] += corr[:, PHYSICAL_DIM:]
        self._d = rotate_disturbance(d_frame, rot, to_world=True)
        self._x, self._anchor = from_frame(est_f, anchor), anchor
        return self._ahead(anchor)

    def _ahead(self, anchor: Array) -> Array:
        """The estimate carried ``input_delay`` steps ahead through the commands already sent: the
        state the command computed now will meet (delay compensation, as a Smith predictor)."""
        x, thrust = self._x, self._thrust
        pending = self._u[1:]
        if not pending:
            return x
        d = rotate_disturbance(self._d, _yaw_rotation(_heading_twist(anchor)), to_world=False)
        for u in pending:
            thrust, mean = self._rotor(thrust, u)
            x = self.step(x, mean, anchor, d)
        return x


def _check_kalman(cfg: Mapping[str, Any]) -> None:
    KalmanSettings(**cfg).validate()


@register("kalman", check=_check_kalman)
def _build_kalman(cfg: Mapping[str, Any], ctx: EstimatorContext) -> DisturbanceKalman:
    settings = KalmanSettings(**cfg)
    settings.validate()
    c = ctx.controller
    if c.lifting is None or not c.model:
        raise ModelError("the kalman estimator needs the identified model (identify/model.npz)")
    A, B, C = (np.asarray(c.model[k], np.float64) for k in ("A", "B", "C"))
    step = model_step(c.lifting, A, B, C, B_d=lifting_jacobian_at_hover(c.lifting) @ disturbance_matrix(c.dt))
    u0 = np.asarray(c.model["u_hover"], np.float64) if "u_hover" in c.model else np.full(INPUT_DIM, c.params.hover_thrust)
    hover = np.zeros((1, STATE_DIM))
    hover[0, 6] = 1.0
    F, _ = linearize_at_hover(lambda x, u: step(x, u, np.repeat(hover, x.shape[0], axis=0)), u0,
                              from_successor=True)
    if settings.covariance == "residuals":
        if ctx.records is None:
            raise ConfigError("covariance", "residuals needs training records (simulate/trajectories.npz)")
        fallback = (_group_diag("process_std", settings.process_std),
                    _group_diag("measurement_std", settings.measurement_std))
        tau = 0.0 if ctx.records_at_rotors else float(settings.motor_time_constant)
        W, V = residual_covariances(ctx.records, step, F, 0 if ctx.records_at_rotors else settings.input_delay,
                                    0.0 if tau == 0 else 1.0 - math.exp(-c.dt / tau), fallback)
    else:
        W = np.diag(_group_diag("process_std", settings.process_std))
        V = np.diag(_group_diag("measurement_std", settings.measurement_std))
    return DisturbanceKalman(step, c.dt, F, W, V, settings)

