"""The world a vehicle flies in, beyond the rigid body: wind, drag, motors, latency, sensors, faults.

A :class:`World` (config group ``world``) adds to the paper's rigid body what every real vehicle
has, each effect switched off by its neutral value:

- **wind**: a mean wind plus Dryden turbulence (MIL-F-8785C low-altitude form), acting through
  linear body and rotor drag on the body-frame air-relative velocity (Faessler et al. 2018,
  rotorpy's drag model), ``F = -R diag(d) R^T (v - w)``. Drag acts in calm air too.
- **motors**: first-order rotor-speed dynamics ``tau domega/dt = omega_c - omega`` with thrust
  ``k_f omega^2`` and rotor-speed limits; a commanded thrust ``T`` is commanded speed
  ``sqrt(T / k_f)``.
- **latency**: a command is applied a whole number of steps after it is computed.
- **sensors**: what the controllers see and what is recorded is the true state plus white noise
  plus a bias that drifts as a random walk.
- **payload step** (mass and inertia added at a time) and **motor fault** (one motor's thrust
  scaled by an efficiency from a time).

:meth:`World.realise` draws everything random for a batch of flights (each flight from its own
seed, so a flight's wind and sensor noise do not depend on which other flights are flown);
:func:`pipeline.simulation.simulate` applies the rest step by step, vectorised over the batch.
``World()`` (every effect off, :attr:`World.ideal`) is the paper's world, flown by the very code
that flew it before the world model existed.
"""

from __future__ import annotations

import math
import zlib
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.dynamics import QuadrotorParams, rk4_step
from pipeline.errors import ConfigError
from pipeline.lazy import lazy_import
from pipeline.noise import NOISE_GROUPS, perturb_states
from pipeline.rotation import quat_to_rotmat

Array = NDArray[np.float64]
scipy_linalg = lazy_import("scipy.linalg")

#: One foot, m (the turbulence model's scales are given in feet).
FOOT = 0.3048
#: Lowest altitude of MIL-F-8785C's low-altitude model, 10 ft, m.
MIN_TURBULENCE_ALTITUDE = 10.0 * FOOT


def _number(key: str, value: Any, low: float = 0.0, *, strict: bool = False, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(key, f"must be a finite number, got {value!r}")
    if value < low or (strict and value == low) or value > high:
        bounds = f"{'>' if strict else '>='} {low:g}" + ("" if high == math.inf else f" and <= {high:g}")
        raise ConfigError(key, f"must be {bounds}, got {value}")
    return float(value)


def _triple(key: str, value: Any) -> tuple[float, float, float]:
    try:
        values = tuple(value)
    except TypeError:
        raise ConfigError(key, f"must be 3 numbers, got {value!r}") from None
    if len(values) != 3:
        raise ConfigError(key, f"must be 3 numbers, got {list(values)}")
    return tuple(_number(f"{key}[{i}]", v) for i, v in enumerate(values))  # type: ignore[return-value]


@dataclass(frozen=True)
class DrydenScales:
    """Intensities and scale lengths of MIL-F-8785C's low-altitude Dryden turbulence.

    With ``h`` the altitude in ft (clamped to >= 10 ft) and ``W20`` the wind speed at 20 ft:
    ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``, ``sigma_w = 0.1 W20``,
    ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``.

    Attributes
    ----------
    sigma
        (u, v, w) standard deviations, m/s: along the mean wind, across it, vertical.
    length
        (L_u, L_v, L_w) scale lengths, m.
    """

    sigma: tuple[float, float, float]
    length: tuple[float, float, float]

    @classmethod
    def low_altitude(cls, w20: float, altitude: float) -> "DrydenScales":
        """The scales at ``altitude`` (m) for a wind of ``w20`` (m/s) at 20 ft."""
        h = max(altitude, MIN_TURBULENCE_ALTITUDE) / FOOT
        base = 0.177 + 0.000823 * h
        length_uv = h / base**1.2 * FOOT
        sigma_w = 0.1 * w20
        sigma_uv = sigma_w / base**0.4
        return cls((sigma_uv, sigma_uv, sigma_w), (length_uv, length_uv, h * FOOT))

    def psd(self, omega: ArrayLike, airspeed: float) -> Array:
        """One-sided Dryden PSDs (3, F) of (u, v, w) at temporal frequencies ``omega`` (F,) rad/s,
        in (m/s)^2 / (rad/s), for a vehicle the turbulence passes at ``airspeed`` m/s (Taylor's
        frozen-field hypothesis); each integrates to ``sigma^2`` over ``[0, inf)``.

        ``Phi_u = sigma_u^2 2 L_u / (pi V) / (1 + (L_u w / V)^2)``;
        ``Phi_v = sigma_v^2 L_v / (pi V) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2``, same for w.
        """
        w = np.asarray(omega, dtype=np.float64)
        out = np.empty((3,) + w.shape)
        for axis, (sigma, length) in enumerate(zip(self.sigma, self.length)):
            s = (length * w / airspeed) ** 2
            if axis == 0:
                out[axis] = sigma**2 * 2.0 * length / (math.pi * airspeed) / (1.0 + s)
            else:
                out[axis] = sigma**2 * length / (math.pi * airspeed) * (1.0 + 3.0 * s) / (1.0 + s) ** 2
        return out

    def filters(self, airspeed: float) -> list[tuple[Array, Array, Array]]:
        """Continuous shaping filters ``(A, B, C)`` of (u, v, w), driven by unit-intensity white
        noise, whose outputs have the PSDs of :meth:`psd` (``|C (jw - A)^-1 B|^2 / pi``).

        u: ``sigma sqrt(2 L / V) / (1 + T s)``; v, w: ``sigma sqrt(L / V) (1 + sqrt(3) T s) / (1 + T s)^2``,
        ``T = L / V``.
        """
        out = []
        for axis, (sigma, length) in enumerate(zip(self.sigma, self.length)):
            a = airspeed / length  # 1 / T
            if axis == 0:
                out.append((np.array([[-a]]), np.array([[sigma * math.sqrt(2.0 * length / airspeed) * a]]),
                            np.array([[1.0]])))
            else:
                # (1 + sqrt3 T s) / (1 + T s)^2 = a^2 (1 + sqrt3 s / a) / (s + a)^2, controllable form.
                gain = sigma * math.sqrt(length / airspeed)
                A = np.array([[0.0, 1.0], [-a * a, -2.0 * a]])
                B = np.array([[0.0], [1.0]])
                C = gain * a * a * np.array([[1.0, math.sqrt(3.0) / a]])
                out.append((A, B, C))
        return out


def discretise(A: Array, B: Array, dt: float) -> tuple[Array, Array, Array]:
    """Exact discretisation of ``dx = A x dt + B dW`` (unit-intensity Wiener ``W``) over ``dt``.

    Returns ``Phi = e^(A dt)``, the covariance ``Q = int_0^dt e^(A s) B B^T e^(A^T s) ds`` of the
    noise added each step (Van Loan's method) and the stationary covariance ``P``
    (``A P + P A^T + B B^T = 0``); sampled at the steps, the discrete process has exactly the
    continuous one's covariances.
    """
    n = A.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -A
    m[:n, n:] = B @ B.T
    m[n:, n:] = A.T
    e = scipy_linalg.expm(m * dt)
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    q = 0.5 * (q + q.T)
    p = scipy_linalg.solve_continuous_lyapunov(A, -B @ B.T)
    return phi, q, 0.5 * (p + p.T)


@dataclass(frozen=True)
class Wind:
    """Mean wind plus Dryden turbulence.

    Attributes
    ----------
    speed
        Mean wind speed, m/s (horizontal); also the turbulence model's ``W20``.
    direction_deg
        Direction the wind blows towards, deg from the world x axis about z; ``None``: drawn
        uniformly per flight.
    turbulence
        Add Dryden turbulence (needs ``speed > 0``: the frozen field passes at the mean wind).
    altitude
        Altitude the turbulence scales are taken at, m (clamped to 10 ft, the model's lowest).
    """

    speed: float = 0.0
    direction_deg: float | None = 0.0
    turbulence: bool = False
    altitude: float = MIN_TURBULENCE_ALTITUDE

    @property
    def scales(self) -> DrydenScales:
        """The turbulence's Dryden scales."""
        return DrydenScales.low_altitude(self.speed, self.altitude)

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an invalid value."""
        _number("speed", self.speed)
        if self.direction_deg is not None:
            _number("direction_deg", self.direction_deg, -math.inf)
        if not isinstance(self.turbulence, bool):
            raise ConfigError("turbulence", f"must be true or false, got {self.turbulence!r}")
        _number("altitude", self.altitude, strict=True)
        if self.turbulence and self.speed == 0:
            raise ConfigError("turbulence", "needs speed > 0 (the turbulence passes the vehicle at the mean wind)")


@dataclass(frozen=True)
class Motors:
    """First-order rotor-speed dynamics, thrust ``k_f omega^2``.

    Attributes
    ----------
    time_constant
        ``tau``, s; 0: the rotors reach the commanded speed at once.
    thrust_coefficient
        ``k_f``, N / (rad/s)^2.
    speed_min, speed_max
        Rotor-speed limits, rad/s; ``None``: those of the vehicle's thrust limits.
    """

    time_constant: float = 0.0
    thrust_coefficient: float = 1.0e-7
    speed_min: float | None = None
    speed_max: float | None = None

    @property
    def ideal(self) -> bool:
        """Whether the rotors give the commanded thrust at once (no lag, no speed limits of their own)."""
        return self.time_constant == 0.0 and self.speed_min is None and self.speed_max is None

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an invalid value."""
        _number("time_constant", self.time_constant)
        _number("thrust_coefficient", self.thrust_coefficient, strict=True)
        low = 0.0 if self.speed_min is None else _number("speed_min", self.speed_min)
        if self.speed_max is not None and not _number("speed_max", self.speed_max) > low:
            raise ConfigError("speed_max", f"must be > speed_min = {low:g}, got {self.speed_max}")

    def limits(self, params: QuadrotorParams) -> tuple[float, float]:
        """Rotor-speed limits (rad/s) for the vehicle ``params``."""
        k = self.thrust_coefficient
        low = math.sqrt(params.motor_thrust_min / k) if self.speed_min is None else float(self.speed_min)
        high = math.sqrt(params.thrust_max / k) if self.speed_max is None else float(self.speed_max)
        return low, high

    def commanded_speed(self, thrust: Array, params: QuadrotorParams) -> Array:
        """Rotor speeds (..., 4), rad/s, commanded for thrusts (..., 4) N, within the limits."""
        low, high = self.limits(params)
        return np.clip(np.sqrt(np.maximum(thrust, 0.0) / self.thrust_coefficient), low, high)

    def step(self, speed: Array, command: Array, dt: float) -> tuple[Array, Array]:
        """Rotor speeds after ``dt`` s and the mean thrust over the step, from speeds ``speed``
        (..., 4) rad/s under the commanded speeds ``command`` (..., 4) held over the step.

        Exact: ``omega(t) = c + (omega_0 - c) e^(-t / tau)``, and the thrust is the mean of
        ``k_f omega(t)^2`` over the step.
        """
        k = self.thrust_coefficient
        if self.time_constant == 0.0:
            return command, k * command * command
        a = math.exp(-dt / self.time_constant)
        r = self.time_constant / dt
        d = speed - command
        mean_sq = command * command + 2.0 * command * d * r * (1.0 - a) + d * d * 0.5 * r * (1.0 - a * a)
        return command + d * a, k * mean_sq


@dataclass(frozen=True)
class Sensors:
    """White noise and a random-walk bias on every measured state component.

    Attributes
    ----------
    noise
        Group (:data:`~pipeline.noise.NOISE_GROUPS`) -> standard deviation per component:
        position m, velocity m/s, attitude rad (a body rotation vector), angular velocity rad/s.
    bias_walk
        Group -> random-walk intensity of the bias, unit per sqrt(s): the bias's standard deviation
        after ``t`` s is ``bias_walk sqrt(t)`` (it starts at zero).
    """

    noise: Mapping[str, float] = field(default_factory=lambda: dict.fromkeys(NOISE_GROUPS, 0.0))
    bias_walk: Mapping[str, float] = field(default_factory=lambda: dict.fromkeys(NOISE_GROUPS, 0.0))

    @property
    def enabled(self) -> bool:
        """Whether the measurement differs from the true state."""
        return any(v > 0 for v in (*self.noise.values(), *self.bias_walk.values()))

    def validate(self) -> None:
        """Raise ConfigError (key ``noise.<group>`` / ``bias_walk.<group>``) for a bad value."""
        for name in ("noise", "bias_walk"):
            values = getattr(self, name)
            if set(values) != set(NOISE_GROUPS):
                raise ConfigError(name, f"must give exactly the groups {', '.join(NOISE_GROUPS)}, got {sorted(values)}")
            for group, value in values.items():
                _number(f"{name}.{group}", value)

    def offsets(self, rng: np.random.Generator, n_samples: int, dt: float) -> Array:
        """Measurement errors (n_samples, 12) of one flight sampled every ``dt`` s: per group
        (position, velocity, attitude rotation vector, angular velocity) white noise plus the
        bias, a random walk from zero."""
        std = np.repeat([float(self.noise[g]) for g in NOISE_GROUPS], 3)
        walk = np.repeat([float(self.bias_walk[g]) for g in NOISE_GROUPS], 3) * math.sqrt(dt)
        white = rng.standard_normal((n_samples, 12)) * std
        steps = rng.standard_normal((n_samples, 12)) * walk
        steps[0] = 0.0
        return white + np.cumsum(steps, axis=0)


@dataclass(frozen=True)
class Payload:
    """Mass and inertia added at ``time`` s (``None``: never)."""

    time: float | None = None
    mass: float = 0.0
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an invalid value."""
        if self.time is not None:
            _number("time", self.time)
        _number("mass", self.mass)
        _triple("inertia", self.inertia)

    def vehicle(self, params: QuadrotorParams) -> QuadrotorParams:
        """The vehicle carrying the payload; its motors and their thrust limits are unchanged."""
        inertia = tuple(j + d for j, d in zip(params.inertia, _triple("inertia", self.inertia)))
        return replace(params, mass=params.mass + self.mass, inertia=inertia, motor_thrust_max=params.thrust_max)


@dataclass(frozen=True)
class MotorFault:
    """Motor ``motor``'s thrust scaled by ``efficiency`` from ``time`` s on (``None``: never)."""

    time: float | None = None
    motor: int = 0
    efficiency: float = 1.0

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an invalid value."""
        if self.time is not None:
            _number("time", self.time)
        if isinstance(self.motor, bool) or self.motor not in (0, 1, 2, 3):
            raise ConfigError("motor", f"must be 0, 1, 2 or 3, got {self.motor!r}")
        _number("efficiency", self.efficiency, strict=True, high=1.0)


def _step_of(time: float | None, dt: float) -> int | None:
    return None if time is None else int(math.ceil(time / dt - 1e-9))


@dataclass(frozen=True)
class Realisation:
    """The random parts of a world drawn for a batch of K flights of N steps.

    Attributes
    ----------
    wind
        (N, K, 3) world-frame wind velocity held over each step, m/s (time-major: the
        simulator reads one step at a time).
    offsets
        (N+1, K, 12) measurement errors at each step (:meth:`Sensors.offsets`), or ``None``.
    """

    wind: Array
    offsets: Array | None


@dataclass(frozen=True)
class World:
    """Everything the simulator adds to the rigid body (module docstring); validated on creation.

    Attributes
    ----------
    name
        What tables and reports call this world.
    wind, motors, sensors, payload, motor_fault
        The effects (:class:`Wind`, :class:`Motors`, :class:`Sensors`, :class:`Payload`,
        :class:`MotorFault`).
    drag
        Linear drag coefficients along the body x, y, z axes, N / (m/s).
    latency_steps
        Steps between computing a command and applying it.
    """

    name: str = "ideal"
    wind: Wind = field(default_factory=Wind)
    drag: tuple[float, float, float] = (0.0, 0.0, 0.0)
    motors: Motors = field(default_factory=Motors)
    latency_steps: int = 0
    sensors: Sensors = field(default_factory=Sensors)
    payload: Payload = field(default_factory=Payload)
    motor_fault: MotorFault = field(default_factory=MotorFault)

    def __post_init__(self) -> None:
        object.__setattr__(self, "drag", tuple(self.drag))
        for key, part in (("wind", self.wind), ("motors", self.motors), ("sensors", self.sensors),
                          ("payload", self.payload), ("motor_fault", self.motor_fault)):
            try:
                part.validate()
            except ConfigError as err:
                raise err.prefixed(key) from None
        _triple("drag", self.drag)
        if isinstance(self.latency_steps, bool) or not isinstance(self.latency_steps, int) or self.latency_steps < 0:
            raise ConfigError("latency_steps", f"must be an integer >= 0, got {self.latency_steps!r}")
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("name", f"must be a non-empty string, got {self.name!r}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "World":
        """The world of a ``world`` config section (``conf/world/*.yaml``), validated."""
        known = {"name", "wind", "drag", "motors", "latency_steps", "sensors", "payload", "motor_fault"}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(unknown[0], f"unknown key; valid: {', '.join(sorted(known))}")
        parts = {"wind": Wind, "motors": Motors, "sensors": Sensors, "payload": Payload, "motor_fault": MotorFault}
        kwargs: dict[str, Any] = {}
        for key, value in cfg.items():
            if key in parts:
                try:
                    kwargs[key] = parts[key](**{k: (dict(v) if isinstance(v, Mapping) else v)
                                                for k, v in dict(value).items()})
                except TypeError as err:
                    raise ConfigError(key, f"invalid entries: {err}") from None
            elif key == "drag":
                kwargs[key] = _triple("drag", value)
            else:
                kwargs[key] = value
        return cls(**kwargs)

    @property
    def ideal(self) -> bool:
        """Whether this world adds nothing to the rigid body (the paper's world): no drag (wind
        acts only through it), ideal motors, no latency, perfect sensors, no payload, no fault."""
        return (not self.drag_active and self.motors.ideal and self.latency_steps == 0
                and not self.sensors.enabled and (self.payload.time is None or self.payload.mass == 0
                                                  and not any(self.payload.inertia))
                and (self.motor_fault.time is None or self.motor_fault.efficiency == 1.0))

    @property
    def drag_active(self) -> bool:
        """Whether drag acts (wind acts only through it)."""
        return any(d > 0 for d in self.drag)

    def vehicle_at(self, params: QuadrotorParams, step: int, dt: float) -> QuadrotorParams:
        """The vehicle flown at ``step`` (with the payload once it is on)."""
        k = _step_of(self.payload.time, dt)
        return params if k is None or step < k else self.payload.vehicle(params)

    def efficiency_at(self, step: int, dt: float) -> Array | None:
        """Per-motor thrust efficiency (4,) at ``step``; ``None`` while every motor is healthy."""
        k = _step_of(self.motor_fault.time, dt)
        if k is None or step < k or self.motor_fault.efficiency == 1.0:
            return None
        eff = np.ones(4)
        eff[self.motor_fault.motor] = self.motor_fault.efficiency
        return eff

    def realise(self, seed: Sequence[int], keys: Sequence[str], n_steps: int, dt: float) -> Realisation:
        """Draw the wind and the measurement errors of flights named ``keys`` (K,) for ``n_steps``
        steps of ``dt`` s; flight ``key`` draws from ``SeedSequence([*seed, crc32(key)])`` only."""
        n = len(keys)
        filters = ([discretise(A, B, dt) + (C,) for A, B, C in self.wind.scales.filters(self.wind.speed)]
                   if self.wind.turbulence else [])
        dims = [f[0].shape[0] for f in filters]
        width = sum(dims)
        start = np.zeros((n, width))
        drive = np.zeros((n_steps, n, width))
        heading = np.zeros(n)
        offsets = np.zeros((n_steps + 1, n, 12)) if self.sensors.enabled else None
        for j, key in enumerate(keys):
            rng = np.random.default_rng(np.random.SeedSequence([*map(int, seed), zlib.crc32(key.encode())]))
            heading[j] = (rng.uniform(-math.pi, math.pi) if self.wind.direction_deg is None
                          else math.radians(self.wind.direction_deg))
            if filters:
                start[j] = rng.standard_normal(width)
                drive[:, j] = rng.standard_normal((n_steps, width))
            if offsets is not None:
                offsets[:, j] = self.sensors.offsets(rng, n_steps + 1, dt)
        along = np.stack([np.cos(heading), np.sin(heading), np.zeros(n)], axis=1)
        across = np.stack([-along[:, 1], along[:, 0], np.zeros(n)], axis=1)
        wind = np.broadcast_to(self.wind.speed * along, (n_steps, n, 3)).copy()
        if filters:
            gust = dryden_series(filters, start, drive)
            wind += gust[..., 0:1] * along + gust[..., 1:2] * across
            wind[..., 2] += gust[..., 2]
        return Realisation(wind, offsets)

    def measure(self, x: Array, offsets: Array | None) -> Array:
        """What the sensors report of true states ``x`` (..., 13) with errors ``offsets`` (..., 12)."""
        return x if offsets is None else perturb_states(x, offsets)


def dryden_series(filters: Sequence[tuple[Array, Array, Array, Array]], start: Array, drive: Array) -> Array:
    """Samples (N, K, 3) of the (u, v, w) turbulence of K flights from discretised shaping filters
    ``(Phi, Q, P, C)`` (:func:`discretise`, one per axis), each flight's filter started from its
    stationary distribution by the standard normals ``start`` (K, n) and driven by ``drive``
    (N, K, n), ``n`` the filters' total order."""
    blocks = [slice(a, b) for a, b in zip(np.cumsum([0] + [f[0].shape[0] for f in filters[:-1]]),
                                         np.cumsum([f[0].shape[0] for f in filters]))]
    phi = _block(blocks, [f[0] for f in filters])
    chol_q = _block(blocks, [np.linalg.cholesky(f[1]) for f in filters])
    out_c = np.zeros((len(filters), blocks[-1].stop))
    for axis, (block, f) in enumerate(zip(blocks, filters)):
        out_c[axis, block] = f[3][0]
    state = _rows_times(start, _block(blocks, [np.linalg.cholesky(f[2]) for f in filters]))
    noise = _rows_times(drive, chol_q)
    out = np.empty(drive.shape[:2] + (len(filters),))
    for k in range(drive.shape[0]):
        out[k] = _rows_times(state, out_c)
        state = _rows_times(state, phi)
        state += noise[k]
    return out


def _block(blocks: Sequence[slice], parts: Sequence[Array]) -> Array:
    out = np.zeros((blocks[-1].stop,) * 2)
    for block, part in zip(blocks, parts):
        out[block, block] = part
    return out


def _rows_times(v: Array, m: Array) -> Array:
    """``v @ m.T`` for ``v`` (..., n) as a fixed sequence of elementwise products and sums, so
    that each row's result does not depend on how many rows there are (BLAS's blocking does)."""
    out = np.zeros(v.shape[:-1] + (m.shape[0],))
    for i, j in zip(*np.nonzero(m)):
        out[..., i] += m[i, j] * v[..., j]
    return out


def drag_force(x: Array, wind: Array, drag: Sequence[float]) -> Array:
    """World-frame drag forces (K, 3), N, on states ``x`` (K, 13) in wind ``wind`` (K, 3) m/s:
    ``-R diag(drag) R^T (v - wind)`` with ``R`` of the attitude and ``drag`` (3,) N / (m/s)."""
    r = quat_to_rotmat(x[:, 6:10] / np.linalg.norm(x[:, 6:10], axis=1, keepdims=True))
    body = np.einsum("kji,kj->ki", r, x[:, 3:6] - wind)
    return -np.einsum("kij,kj->ki", r, body * np.asarray(drag, dtype=np.float64))


class Plant:
    """The world's actuators and air for one batch of flights: latency, motors, fault, payload,
    wind and drag around the rigid body, one step at a time (vectorised over the K flights).

    Parameters
    ----------
    world
        The world.
    params
        The nominal vehicle (its thrust limits bound the rotor speeds).
    realisation
        The batch's draws (:meth:`World.realise`).
    dt
        Step, s.
    """

    def __init__(self, world: World, params: QuadrotorParams, realisation: Realisation, dt: float) -> None:
        self.world, self.params, self.realisation, self.dt = world, params, realisation, dt
        self._queue: deque[Array] = deque()
        self._speed: Array | None = None

    def step(self, x: Array, command: Array, k: int) -> tuple[Array, Array]:
        """States (K, 13) after step ``k`` from ``x`` (K, 13) under the thrusts ``command`` (K, 4) N
        computed at step ``k``, and the thrusts (K, 4) the rotors gave over the step (mean, N).

        The rotors get the command of step ``k - latency_steps`` (the first command until then),
        start at the speed of the first one they get, and follow it with the motors' lag.
        """
        world = self.world
        if world.latency_steps:
            if not self._queue:
                self._queue.extend([command] * world.latency_steps)
            self._queue.append(command)
            command = self._queue.popleft()
        if world.motors.ideal:
            thrust = command
        else:
            target = world.motors.commanded_speed(command, self.params)
            self._speed, thrust = world.motors.step(target if self._speed is None else self._speed, target,
                                                    self.dt)
        efficiency = world.efficiency_at(k, self.dt)
        if efficiency is not None:
            thrust = thrust * efficiency
        drag = (world.drag, self.realisation.wind[k]) if world.drag_active else None
        return rk4_step(x, thrust, world.vehicle_at(self.params, k, self.dt), self.dt, drag), thrust
