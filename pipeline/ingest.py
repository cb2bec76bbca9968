"""Flights recorded elsewhere (ROS 2 bags, PX4 ULogs, CSV) in the simulator's schema.

A reader (:data:`READERS`, one module each: :mod:`pipeline.ingest_csv`, :mod:`pipeline.ingest_ros2`,
:mod:`pipeline.ingest_ulog`) turns one source file into :class:`Streams`: time-stamped position,
velocity, attitude, body rates and actuator inputs, each on its own clock, in the source's
conventions. Everything after that is shared:

1. :func:`to_canonical`: declared conventions (:class:`Conventions`) to the pipeline's
   (:mod:`pipeline.state`): world ENU, body FLU, scalar-first quaternion, world-frame velocity,
   SI units.
2. :meth:`InputMap.thrusts`: rotor speeds or normalised commands to thrusts, and the source's motor
   layout (its mixer matrix) to the pipeline's X layout with the same wrench.
3. :func:`segments` and :func:`resample`: streams cut at gaps and jumps, each piece resampled to
   the model's ``dt`` (linear for vectors, slerp for attitudes, zero-order hold for inputs) and
   cut into flights of one length (the schema's single time grid).
4. :func:`estimate_hover` and :func:`flat_reference`: the hover input (and the mass, when thrusts
   are in newtons) from the data, and references from the recorded flat outputs.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from pipeline.dynamics import QuadrotorParams, mixer_matrix
from pipeline.errors import ConfigError, DataError
from pipeline.rotation import quat_multiply, quat_to_euler, quat_to_rotmat
from pipeline.trajectories import FlatOutputs, Reference, reference_from_flat_outputs

Array = NDArray[np.float64]

#: The streams a reader returns, each ``(t (n,) s, values (n, d))``.
STREAM_DIMS: dict[str, int] = {"position": 3, "velocity": 3, "attitude": 4, "angular_velocity": 3, "input": 4}
#: Readers by ``ingest.source``: module with a ``read(path, cfg) -> Streams`` function.
READERS: dict[str, str] = {"csv": "pipeline.ingest_csv", "ros2": "pipeline.ingest_ros2", "ulog": "pipeline.ingest_ulog"}

WORLDS = ("enu", "ned")
BODIES = ("flu", "frd")
QUATERNION_ORDERS = ("wxyz", "xyzw")
VELOCITY_FRAMES = ("world", "body")
INPUT_KINDS = ("thrust", "rotor_speed", "normalized")

# NED -> ENU swaps north and east and flips down; FRD -> FLU flips y and z. Both are proper
# rotations: 180 deg about (1, 1, 0) / sqrt 2 and about x.
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
_Q_NED_TO_ENU = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])
_Q_FRD_TO_FLU = np.array([0.0, 1.0, 0.0, 0.0])
#: Two sample times closer than this (s) are the same instant (a bag's nanosecond stamps).
TIME_TOLERANCE = 1e-9


@dataclass
class Streams:
    """What a reader found in one source file, in the source's conventions.

    Attributes
    ----------
    signals
        Stream name (:data:`STREAM_DIMS`) -> ``(t (n,), values (n, d))``, time in s on the
        source's clock, increasing.
    vehicle
        Vehicle parameters the file itself records (our exported bags), else empty.
    """

    signals: dict[str, tuple[Array, Array]]
    vehicle: dict[str, Any] = field(default_factory=dict)


def stream(t: Any, values: Any, name: str, source: str) -> tuple[Array, Array]:
    """``(t, values)`` as float64, sorted by time with repeated stamps dropped, checked.

    Raises
    ------
    DataError
        Empty, wrong width, or non-finite times (naming ``source`` and the stream).
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    values = np.asarray(values, dtype=np.float64).reshape(t.size, -1)
    if t.size == 0:
        raise DataError(f"{source}: stream {name!r} has no samples")
    if values.shape[1] < STREAM_DIMS[name]:
        raise DataError(f"{source}: stream {name!r} has {values.shape[1]} components, needs {STREAM_DIMS[name]}")
    if not np.all(np.isfinite(t)):
        raise DataError(f"{source}: stream {name!r} has non-finite time stamps")
    order = np.argsort(t, kind="stable")
    t, values = t[order], values[order, : STREAM_DIMS[name]]
    keep = np.concatenate([[True], np.diff(t) > TIME_TOLERANCE])
    return t[keep], values[keep]


def read_source(source: str, path: str, cfg: Mapping[str, Any]) -> Streams:
    """Read one source file with the reader of ``source`` (:data:`READERS`)."""
    if source not in READERS:
        raise ConfigError("source", f"unknown source {source!r}; valid: {', '.join(READERS)}")
    try:
        module = importlib.import_module(READERS[source])
    except ImportError as exc:
        raise ConfigError("source", f"{source} needs the optional `ingest` extra "
                          f"(pip install -c requirements.lock -r requirements-ingest.lock): {exc}") from None
    return module.read(path, cfg)


# --------------------------------------------------------------------------------------------
# Conventions
# --------------------------------------------------------------------------------------------


def _choice(key: str, value: str, valid: Sequence[str]) -> str:
    if value not in valid:
        raise ConfigError(key, f"must be one of {', '.join(valid)}, got {value!r}")
    return value


@dataclass(frozen=True)
class Conventions:
    """How a source states its flights.

    Attributes
    ----------
    world
        ``enu`` (ROS REP 103; the pipeline's) or ``ned`` (PX4) world frame.
    body
        ``flu`` (ROS; the pipeline's) or ``frd`` (PX4) body frame; body rates and the mixer are
        in it, and the attitude rotates it into ``world``.
    quaternion
        Component order of the attitude, ``wxyz`` or ``xyzw`` (readers of named fields pass ``wxyz``).
    velocity_frame
        ``world`` or ``body`` (nav_msgs/Odometry's twist is in the child, i.e. body, frame).
    time_scale, length_scale
        Source time and length units in s and m (1e-6: microseconds; 1e-3: millimetres).
    angular_velocity_scale
        Source body-rate unit in rad/s (pi / 180 for deg/s).
    """

    world: str = "enu"
    body: str = "flu"
    quaternion: str = "wxyz"
    velocity_frame: str = "world"
    time_scale: float = 1.0
    length_scale: float = 1.0
    angular_velocity_scale: float = 1.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "Conventions":
        conv = cls(**cfg)
        _choice("world", conv.world, WORLDS)
        _choice("body", conv.body, BODIES)
        _choice("quaternion", conv.quaternion, QUATERNION_ORDERS)
        _choice("velocity_frame", conv.velocity_frame, VELOCITY_FRAMES)
        for key in ("time_scale", "length_scale", "angular_velocity_scale"):
            value = getattr(conv, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(key, f"must be a finite number > 0, got {value}")
        return conv


def canonical_attitude(q: Array, conv: Conventions) -> Array:
    """Scalar-first unit quaternions (n, 4) rotating FLU into ENU, of the source's ``q`` (n, 4)."""
    q = np.asarray(q, dtype=np.float64)
    if conv.quaternion == "xyzw":
        q = q[:, [3, 0, 1, 2]]
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if not np.all(norm > 0.5):
        raise DataError(f"attitude quaternion of norm {float(norm.min()):.3g} (expected unit)")
    # Unit to rounding already: left as it is, so our own flights come back bit for bit.
    q = np.where(np.abs(norm - 1.0) > 1e-12, q / norm, q)
    if conv.world == "ned":
        q = quat_multiply(_Q_NED_TO_ENU, q)
    if conv.body == "frd":
        q = quat_multiply(q, _Q_FRD_TO_FLU)
    # One sign along the flight (q and -q are the same attitude; the lifting sees the sign).
    flips = np.concatenate([[False], np.einsum("ij,ij->i", q[1:], q[:-1]) < 0])
    sign = np.where(np.logical_xor.accumulate(flips), -1.0, 1.0)
    return q * sign[:, None] * (1.0 if q[0, 0] >= 0 else -1.0)


def to_canonical(streams: Streams, conv: Conventions) -> dict[str, tuple[Array, Array]]:
    """The streams in the pipeline's conventions (ENU, FLU, wxyz, world velocity, s, m, rad/s).

    A body-frame velocity is rotated into the world by the attitude interpolated at its stamps.
    Inputs are passed on as they are (:class:`InputMap` converts them).
    """
    s = streams.signals
    world = _NED_TO_ENU if conv.world == "ned" else np.eye(3)
    body = _FRD_TO_FLU if conv.body == "frd" else np.eye(3)
    t_q, q = s["attitude"][0] * conv.time_scale, canonical_attitude(s["attitude"][1], conv)
    out = {
        "position": (s["position"][0] * conv.time_scale, s["position"][1] * conv.length_scale @ world.T),
        "attitude": (t_q, q),
        "angular_velocity": (s["angular_velocity"][0] * conv.time_scale,
                             s["angular_velocity"][1] * conv.angular_velocity_scale @ body.T),
        "input": (s["input"][0] * conv.time_scale, s["input"][1]),
    }
    t_v, v = s["velocity"][0] * conv.time_scale, s["velocity"][1] * conv.length_scale
    if conv.velocity_frame == "body":
        rot = quat_to_rotmat(sample(t_q, q, t_v, "attitude"))
        v = np.einsum("nij,nj->ni", rot, v @ body.T)
    else:
        v = v @ world.T
    out["velocity"] = (t_v, v)
    return out


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InputMap:
    """From the source's actuator values to the pipeline's four motor thrusts.

    Attributes
    ----------
    kind
        ``thrust`` (N), ``rotor_speed`` (rad/s; ``T = thrust_coefficient w^2``) or
        ``normalized`` (command in [0, 1]; ``T = thrust_max (curve c^2 + (1 - curve) c)``, PX4's
        ``THR_MDL_FAC``; without ``thrust_max`` the commands stay in their own unit).
    thrust_coefficient
        N / (rad/s)^2, for ``rotor_speed``.
    thrust_max
        Thrust of one motor at command 1, N, for ``normalized`` (``None``: unknown).
    curve
        Quadratic share of the thrust curve, in [0, 1], for ``normalized``.
    mixer
        (4, 4) rows ``[F, tau_x, tau_y, tau_z]`` per unit of each source motor's thrust, in the
        source's body frame (``None``: the source uses the pipeline's X layout, motor order and
        body frame).
    """

    kind: str = "thrust"
    thrust_coefficient: float | None = None
    thrust_max: float | None = None
    curve: float = 0.0
    mixer: Array | None = None

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "InputMap":
        kind = _choice("kind", cfg["kind"], INPUT_KINDS)
        coefficient, thrust_max, curve = cfg["thrust_coefficient"], cfg["thrust_max"], float(cfg["curve"])
        if kind == "rotor_speed" and not (coefficient is not None and math.isfinite(coefficient) and coefficient > 0):
            raise ConfigError("thrust_coefficient", f"must be > 0 (N/(rad/s)^2) for rotor speeds, got {coefficient}")
        if thrust_max is not None and not (math.isfinite(thrust_max) and thrust_max > 0):
            raise ConfigError("thrust_max", f"must be null or > 0 (N), got {thrust_max}")
        if not 0.0 <= curve <= 1.0:
            raise ConfigError("curve", f"must be in [0, 1], got {curve}")
        mixer = None
        if cfg["mixer"] is not None:
            mixer = np.asarray(cfg["mixer"], dtype=np.float64)
            if mixer.shape != (4, 4) or not np.all(np.isfinite(mixer)):
                raise ConfigError("mixer", f"must be 4 rows of 4 finite numbers, got shape {mixer.shape}")
            if np.linalg.matrix_rank(mixer) < 4:
                raise ConfigError("mixer", "is singular: the four motors do not span thrust and three torques")
        return cls(kind, coefficient, thrust_max, curve, mixer)

    @property
    def in_newtons(self) -> bool:
        """Whether :meth:`thrusts` returns newtons (else the commands' own unit)."""
        return self.kind != "normalized" or self.thrust_max is not None

    def geometry(self) -> tuple[float, float] | None:
        """Arm length (m) and drag-torque constant (m) of the pipeline's X layout that produces the
        mixer's wrench, or ``None`` without a mixer: the mean magnitudes of its torque rows."""
        if self.mixer is None:
            return None
        return float(np.mean(np.abs(self.mixer[1:3]))), float(np.mean(np.abs(self.mixer[3])))

    def thrusts(self, values: Array, body: str) -> Array:
        """Motor thrusts (n, 4) of the pipeline's layout from the source's actuator values (n, 4)
        (``body``: the source's body frame, the mixer's). With a mixer, the thrusts of the X
        layout of :meth:`geometry` that give the same wrench."""
        c = np.asarray(values, dtype=np.float64)
        if self.kind == "rotor_speed":
            thrust = self.thrust_coefficient * c * np.abs(c)
        elif self.kind == "normalized":
            thrust = (self.curve * c * c + (1.0 - self.curve) * c) * (self.thrust_max or 1.0)
        else:
            thrust = c
        if self.mixer is None:
            return thrust
        flip = _FRD_TO_FLU if body == "frd" else np.eye(3)
        wrench = thrust @ self.mixer.T
        wrench[:, 1:] = wrench[:, 1:] @ flip.T
        arm, drag = self.geometry()
        ours = mixer_matrix(QuadrotorParams(arm_length=arm, c_tau=drag))
        return np.linalg.solve(ours, wrench.T).T


# --------------------------------------------------------------------------------------------
# Segments and resampling
# --------------------------------------------------------------------------------------------


def slerp(q0: Array, q1: Array, s: Array) -> Array:
    """Spherical interpolation between unit quaternions ``q0``, ``q1`` (n, 4) at fractions ``s`` (n,),
    along the shorter arc."""
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-8
    sin = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / sin)
    w1 = np.where(small, s, np.sin(s * theta) / sin)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sample(t: Array, values: Array, t_query: Array, name: str) -> Array:
    """``values`` (n, d) stamped ``t`` (n,) at times ``t_query`` (m,) inside ``[t[0], t[-1]]``.

    Samples stamped at a query time (within :data:`TIME_TOLERANCE`) are taken as they are, so
    flights already on the grid come back unchanged. Otherwise: inputs (``name == "input"``) are
    held from the last sample at or before the query (zero-order hold: a command acts until the
    next one), attitudes are slerped, everything else is interpolated linearly.
    """
    idx = np.clip(np.searchsorted(t, t_query - TIME_TOLERANCE, side="left"), 0, t.size - 1)
    exact = np.abs(t[idx] - t_query) <= TIME_TOLERANCE
    hi = np.clip(np.searchsorted(t, t_query, side="right"), 1, t.size - 1)
    lo = hi - 1
    if name == "input":
        before = np.clip(np.searchsorted(t, t_query + TIME_TOLERANCE, side="right") - 1, 0, t.size - 1)
        out = values[before].copy()
    else:
        span = t[hi] - t[lo]
        s = np.clip((t_query - t[lo]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
        if name == "attitude":
            out = slerp(values[lo], values[hi], s)
        else:
            out = values[lo] + s[:, None] * (values[hi] - values[lo])
    out[exact] = values[idx[exact]]
    return out


@dataclass(frozen=True)
class Cutting:
    """How recorded streams become flights of the model's grid.

    Attributes
    ----------
    dt
        The model's step, s.
    flight_duration
        Length of every flight, s (the schema holds flights of one length); a piece's remainder
        shorter than this is left out.
    max_gap
        Longest time between two samples of any stream inside one flight, s.
    max_jump
        Largest position step between two grid points, m (a reset of the estimator).
    max_attitude_jump
        Largest attitude change between two grid points, rad.
    """

    dt: float
    flight_duration: float
    max_gap: float
    max_jump: float
    max_attitude_jump: float

    def validate(self) -> None:
        for key in ("dt", "flight_duration", "max_gap", "max_jump", "max_attitude_jump"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(key, f"must be a finite number > 0, got {value}")
        if self.flight_duration < self.dt:
            raise ConfigError("flight_duration", f"must be at least dt = {self.dt} s, got {self.flight_duration}")

    @property
    def n_steps(self) -> int:
        """Steps of one flight."""
        return int(round(self.flight_duration / self.dt))


def segments(signals: Mapping[str, tuple[Array, Array]], max_gap: float) -> list[tuple[float, float]]:
    """Time intervals ``(start, end)`` over which every stream has samples no more than ``max_gap``
    apart, in time order. The last input holds for up to ``max_gap`` after it (a flight's last
    state comes one step after its last command)."""
    held = {name: max_gap if name == "input" else 0.0 for name in signals}
    start = max(t[0] for t, _ in signals.values())
    end = min(t[-1] + held[name] for name, (t, _) in signals.items())
    gaps = sorted((min(float(t[i]) + held[name], float(t[i + 1])), float(t[i + 1])) for name, (t, _) in signals.items()
                  for i in np.flatnonzero(np.diff(t) > max_gap + TIME_TOLERANCE))
    pieces, here = [], start
    for a, b in gaps:
        if b <= here:
            continue
        if a > here:
            pieces.append((here, min(a, end)))
        here = max(here, b)
    pieces.append((here, end))
    return [(a, b) for a, b in pieces if b > a]


def resample(signals: Mapping[str, tuple[Array, Array]], cut: Cutting) -> list[tuple[Array, Array, float]]:
    """The streams on the grid ``start + k dt`` of each gap-free piece, split at jumps and cut
    into flights of :attr:`Cutting.n_steps` steps.

    Returns
    -------
    list of (x (N+1, 13), u (N, 4), t0)
        States, inputs (in the units of the input stream) and each flight's start time, s.
    """
    n = cut.n_steps
    flights = []
    for a, b in segments(signals, cut.max_gap):
        grid = a + cut.dt * np.arange(int(math.floor((b - a) / cut.dt + 1e-9)) + 1)
        if grid.size < n + 1:
            continue
        parts = {name: sample(t, v, grid, name) for name, (t, v) in signals.items()}
        x = np.concatenate([parts["position"], parts["velocity"], parts["attitude"], parts["angular_velocity"]], axis=1)
        step = np.linalg.norm(np.diff(x[:, 0:3], axis=0), axis=1)
        turn = 2.0 * np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", x[1:, 6:10], x[:-1, 6:10])), 0.0, 1.0))
        breaks = np.flatnonzero((step > cut.max_jump) | (turn > cut.max_attitude_jump)) + 1
        for lo, hi in zip(np.r_[0, breaks], np.r_[breaks, grid.size]):
            for first in range(lo, hi - n, n):
                flights.append((x[first:first + n + 1], parts["input"][first:first + n], float(grid[first])))
    return flights


# --------------------------------------------------------------------------------------------
# Vehicle and references from the data
# --------------------------------------------------------------------------------------------


def estimate_hover(x: Array, u: Array, dt: float, gravity: float) -> tuple[float, float]:
    """Least-squares ratio of total input to specific thrust, and its relative residual.

    Along the thrust axis ``b3`` the rigid body obeys ``sum(u) = c (a + g e3) . b3`` with ``c``
    the mass when ``u`` is in newtons (drag neglected); ``c`` is fitted over every step of the
    flights ``x`` (K, N+1, 13), ``u`` (K, N, 4) with ``a`` the central difference of the velocity.
    The hover input per motor is ``c g / 4``.

    Returns
    -------
    (c, relative RMS residual)
    """
    a = (x[:, 2:, 3:6] - x[:, :-2, 3:6]) / (2.0 * dt)
    b3 = quat_to_rotmat(x[:, 1:-1, 6:10])[..., :, 2]
    s = np.einsum("kni,kni->kn", a + np.array([0.0, 0.0, gravity]), b3).ravel()
    total = u[:, 1:].sum(axis=-1).ravel()
    c = float(s @ total / (s @ s))
    if not (math.isfinite(c) and c > 0):
        raise DataError(f"hover input cannot be estimated from the flights (fit {c:.3g}); set ingest.vehicle.mass "
                        f"or ingest.vehicle.hover_input")
    return c, float(np.sqrt(np.mean((total - c * s) ** 2)) / np.sqrt(np.mean(total**2)))


#: Degree of the local polynomial the flat outputs are differentiated through (up to snap: 4).
SMOOTHING_DEGREE = 5


def flat_reference(x: Array, dt: float, params: QuadrotorParams, window: int) -> Reference:
    """References of the recorded flights ``x`` (K, N+1, 13): their own flat outputs (position and
    heading) through differential flatness (:func:`~pipeline.trajectories.reference_from_flat_outputs`).

    The flat outputs and their derivatives up to snap are those of a degree-5 polynomial fitted
    by least squares over a centred ``window`` of steps (odd, >= 7; Savitzky-Golay), the edges
    from the first and last window's fit. Measured on simulated flights against their exact
    references (window 21): body-rate error 0.014 rad/s RMS, 0.07 rad/s at most; repeated
    finite differences with moving averages erred by up to 56 rad/s at the ends.
    """
    def fit(y: Array, deriv: int) -> Array:
        return savgol_filter(y, window, SMOOTHING_DEGREE, deriv=deriv, delta=dt, axis=1, mode="interp")

    p, v, a, j, s = (fit(x[..., 0:3], k) for k in range(5))
    psi = np.unwrap(quat_to_euler(x[..., 6:10])[..., 2], axis=1)
    psi, psi_dot, psi_ddot = (fit(psi, k) for k in range(3))
    t = dt * np.arange(x.shape[1])
    return reference_from_flat_outputs(t, FlatOutputs(p, v, a, j, s), psi, psi_dot, psi_ddot, params)
