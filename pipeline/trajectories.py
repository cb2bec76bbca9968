"""Reference trajectories: random families of flat outputs and the full reference state from them.

A family draws per-flight parameters from a seeded generator and gives analytic position,
velocity, acceleration and jerk. :func:`reference_from_flat_outputs` turns those (plus a heading)
into the full 13-dimensional reference state by differential flatness, together with the
feedforward motor thrusts, so controllers and models can be compared on every state component.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.dynamics import QuadrotorParams, cross, hover_state, wrench_to_thrusts
from pipeline.errors import ConfigError, DataError
from pipeline.registry import Registry
from pipeline.rotation import rotmat_to_quat, vee

Array = NDArray[np.float64]

#: Heading references (see :func:`heading`): the nose fixed at 0, at a constant heading drawn
#: from [-pi, pi), along the horizontal path tangent, or turning slowly at a constant rate.
YAW_MODES: tuple[str, ...] = ("zero", "constant", "tangent", "sweep")


class ReferenceSample(NamedTuple):
    """The reference at one time step for ``K`` flights.

    Attributes
    ----------
    x
        (K, 13) reference state.
    acc
        (K, 3) reference acceleration, world frame, m/s^2.
    u
        (K, 4) feedforward motor thrusts, N.
    """

    x: Array
    acc: Array
    u: Array


@dataclass(frozen=True)
class Reference:
    """Reference trajectories of ``K`` flights on a common time grid of ``N + 1`` points.

    Attributes
    ----------
    t
        (N+1,) time, s, starting at 0.
    x
        (K, N+1, 13) reference state from differential flatness.
    acc
        (K, N+1, 3) acceleration, world frame, m/s^2.
    jerk
        (K, N+1, 3) jerk, world frame, m/s^3.
    u
        (K, N+1, 4) feedforward motor thrusts, N (unclipped): the wrench under which the model
        follows the reference exactly (``J omegadot + omega x J omega`` torque included).
    describe
        One JSON-ready dict per flight with the parameters that generated it.
    """

    t: Array
    x: Array
    acc: Array
    jerk: Array
    u: Array
    describe: list[dict[str, Any]] = field(default_factory=list)

    @property
    def n_flights(self) -> int:
        """Number of flights ``K``."""
        return self.x.shape[0]

    @property
    def n_steps(self) -> int:
        """Number of time steps ``N`` (the grid has ``N + 1`` points)."""
        return self.t.shape[0] - 1

    @property
    def dt(self) -> float:
        """Grid spacing, s."""
        return float(self.t[1] - self.t[0])

    def sample(self, k: int) -> ReferenceSample:
        """Reference at grid index ``k`` for all flights.

        Copies in column-major order, so each state component is one contiguous run of K values
        (the layout the controllers and the integrator compute in).
        """
        return ReferenceSample(
            np.asfortranarray(self.x[:, k]), np.asfortranarray(self.acc[:, k]), np.asfortranarray(self.u[:, k])
        )


def _range(key: str, value: Sequence[float], lower: float) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(key, f"must be a range [lo, hi], got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ConfigError(key, f"must be finite, got [{lo:g}, {hi:g}]")
    if lo > hi:
        raise ConfigError(key, f"inverted range [{lo:g}, {hi:g}]; lower bound must be <= upper")
    if lo < lower:
        raise ConfigError(key, f"must be >= {lower:g}, got [{lo:g}, {hi:g}]")
    return lo, hi


class FlatOutputs(NamedTuple):
    """Analytic position (m), velocity (m/s), acceleration (m/s^2), jerk (m/s^3) and snap (m/s^4).

    Each (K, N+1, 3), world frame. Snap fixes the angular acceleration and so the feedforward torque.
    """

    p: Array
    v: Array
    a: Array
    j: Array
    s: Array


class TrajectoryFamily(Protocol):
    """A random family of reference trajectories."""

    name: str

    def validate(self) -> None:
        """Raise ConfigError for an invalid range (key = field name)."""

    def sample_params(self, n: int, rng: np.random.Generator) -> list[dict[str, float]]:
        """Draw ``n`` flights' parameters."""

    def flat_outputs(self, t: Array, flights: list[dict[str, float]], duration: float) -> FlatOutputs:
        """Analytic flat outputs (with snap) of the given flights on the grid ``t`` (N+1,)."""


@dataclass(frozen=True)
class HelixFamily:
    """Helices about the world z axis, as in the paper's data set.

    Flight ``i`` follows ``p(t) = [r cos(w t + phi), r sin(w t + phi), h t / T]``: one radius
    ``r`` (m), a climb ``h`` (m) over the whole flight of duration ``T``, angular rate ``w``
    (rad/s) and phase ``phi ~ U(0, 2 pi)``, each drawn uniformly from its range. The paper gives
    radius 1-5 m and height 1-6 m; it does not give the angular rate, so 0.3-0.8 rad/s is our
    choice (at most ~3.2 m/s^2 centripetal acceleration, well inside the thrust limit).

    Attributes
    ----------
    radius
        ``(lo, hi)`` helix radius, m.
    height
        ``(lo, hi)`` climb over the flight, m.
    angular_rate
        ``(lo, hi)`` rate about the helix axis, rad/s.
    """

    radius: tuple[float, float] = (1.0, 5.0)
    height: tuple[float, float] = (1.0, 6.0)
    angular_rate: tuple[float, float] = (0.3, 0.8)
    name: str = field(default="helix", init=False)

    def __post_init__(self) -> None:
        _tuple_fields(self, ("radius", "height", "angular_rate"))

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for a malformed, non-finite, inverted or negative range."""
        _range("radius", self.radius, 0.0)
        _range("height", self.height, 0.0)
        _range("angular_rate", self.angular_rate, 0.0)

    def sample_params(self, n: int, rng: np.random.Generator) -> list[dict[str, float]]:
        """Draw ``n`` flights: dicts with ``radius``, ``height``, ``angular_rate``, ``phase``."""
        radius = rng.uniform(*self.radius, size=n)
        height = rng.uniform(*self.height, size=n)
        rate = rng.uniform(*self.angular_rate, size=n)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=n)
        return [
            {"radius": float(r), "height": float(h), "angular_rate": float(w), "phase": float(f)}
            for r, h, w, f in zip(radius, height, rate, phase)
        ]

    def flat_outputs(self, t: Array, flights: list[dict[str, float]], duration: float) -> FlatOutputs:
        """Analytic position, velocity, acceleration, jerk and snap of the helices, each (K, N+1, 3)."""
        r = np.array([f["radius"] for f in flights])[:, None]
        w = np.array([f["angular_rate"] for f in flights])[:, None]
        climb = np.array([f["height"] for f in flights])[:, None] / duration
        theta = w * t[None, :] + np.array([f["phase"] for f in flights])[:, None]
        c, s = np.cos(theta), np.sin(theta)
        zero = np.zeros_like(theta)
        p = np.stack([r * c, r * s, climb * t[None, :]], axis=-1)
        v = np.stack([-r * w * s, r * w * c, np.broadcast_to(climb, theta.shape)], axis=-1)
        a = np.stack([-r * w**2 * c, -r * w**2 * s, zero], axis=-1)
        j = np.stack([r * w**3 * s, -r * w**3 * c, zero], axis=-1)
        snap = np.stack([r * w**4 * c, r * w**4 * s, zero], axis=-1)
        return FlatOutputs(p, v, a, j, snap)


def _tuple_fields(obj: Any, keys: Sequence[str]) -> None:
    # Configs hand over lists; tuples keep the instance hashable and immutable.
    for key in keys:
        value = getattr(obj, key)
        if not isinstance(value, tuple) and isinstance(value, Sequence) and not isinstance(value, str):
            object.__setattr__(obj, key, tuple(value))


@dataclass(frozen=True)
class LemniscateFamily:
    """Figure-8 flights (lemniscate of Gerono) in a randomly oriented horizontal plane, climbing.

    With ``s = w t + phi`` the path is ``a sin(s)`` along the axis at angle ``theta`` and
    ``(b / 2) sin(2 s)`` across it, ``b = aspect * a``, plus a climb ``h t / T``. The speed never
    vanishes (``cos s`` and ``cos 2 s`` are not zero together), so the tangent heading is defined
    everywhere; unlike a helix, the turn rate reverses sign twice per period.

    Attributes
    ----------
    size
        ``(lo, hi)`` half-length ``a`` of the figure along its long axis, m.
    aspect
        ``(lo, hi)`` width-to-length ratio ``b / a``.
    height
        ``(lo, hi)`` climb over the flight, m.
    angular_rate
        ``(lo, hi)`` parameter rate ``w``, rad/s (one figure-8 per ``2 pi / w`` s).
    """

    size: tuple[float, float] = (1.5, 4.0)
    aspect: tuple[float, float] = (0.5, 1.0)
    height: tuple[float, float] = (0.0, 3.0)
    angular_rate: tuple[float, float] = (0.3, 0.7)
    name: str = field(default="lemniscate", init=False)

    def __post_init__(self) -> None:
        _tuple_fields(self, ("size", "aspect", "height", "angular_rate"))

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for a malformed, non-finite, inverted or negative range."""
        for key in ("size", "aspect", "height", "angular_rate"):
            _range(key, getattr(self, key), 0.0)

    def sample_params(self, n: int, rng: np.random.Generator) -> list[dict[str, float]]:
        """Draw ``n`` flights: ``size``, ``aspect``, ``height``, ``angular_rate``, ``phase``, ``orientation``."""
        size = rng.uniform(*self.size, size=n)
        aspect = rng.uniform(*self.aspect, size=n)
        height = rng.uniform(*self.height, size=n)
        rate = rng.uniform(*self.angular_rate, size=n)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=n)
        orientation = rng.uniform(-np.pi, np.pi, size=n)
        return [{"size": float(a), "aspect": float(b), "height": float(h), "angular_rate": float(w),
                 "phase": float(f), "orientation": float(o)}
                for a, b, h, w, f, o in zip(size, aspect, height, rate, phase, orientation)]

    def flat_outputs(self, t: Array, flights: list[dict[str, float]], duration: float) -> FlatOutputs:
        """Analytic position, velocity, acceleration, jerk and snap, each (K, N+1, 3)."""
        col = lambda key: np.array([f[key] for f in flights])[:, None]  # noqa: E731
        a, w = col("size"), col("angular_rate")
        b = a * col("aspect")
        s = w * t[None, :] + col("phase")
        s1, c1, s2, c2 = np.sin(s), np.cos(s), np.sin(2 * s), np.cos(2 * s)
        # d^k/dt^k of (a sin s, (b/2) sin 2s), k = 0..4.
        along = [a * s1, a * w * c1, -a * w**2 * s1, -a * w**3 * c1, a * w**4 * s1]
        across = [0.5 * b * s2, b * w * c2, -2 * b * w**2 * s2, -4 * b * w**3 * c2, 8 * b * w**4 * s2]
        climb = col("height") / duration
        vertical = [climb * t[None, :], np.broadcast_to(climb, s.shape)] + [np.zeros_like(s)] * 3
        co, so = np.cos(col("orientation")), np.sin(col("orientation"))
        outs = [np.stack([co * p - so * q, so * p + co * q, z], axis=-1)
                for p, q, z in zip(along, across, vertical)]
        return FlatOutputs(*outs)


@dataclass(frozen=True)
class MultisineFamily:
    """Random smooth 3-D flights: a horizontal cruise plus a sum of sines on every axis.

    ``p(t) = v0 t + sum_i A_i sin(w_i t + phi_i)`` per axis, with ``n_components`` sines per
    axis. It stresses the model where helices and figure-8s do not: vertical accelerations (the
    collective thrust varies), several frequencies at once, no periodic path, and a drift away
    from the start. The horizontal sines' velocity amplitude is scaled to at most
    ``max_wobble`` times the cruise speed, so the horizontal speed stays above
    ``(1 - max_wobble) |v0|`` and the tangent heading is defined everywhere.

    Attributes
    ----------
    cruise_speed
        ``(lo, hi)`` horizontal drift speed ``|v0|``, m/s (direction uniform).
    horizontal_amplitude
        ``(lo, hi)`` amplitude of each horizontal sine before the wobble cap, m.
    vertical_amplitude
        ``(lo, hi)`` amplitude of each vertical sine, m.
    frequency
        ``(lo, hi)`` angular frequency of each sine, rad/s.
    n_components
        Sines per axis (>= 1).
    max_wobble
        Cap on the horizontal sines' speed as a fraction of the cruise speed, in [0, 1).
    """

    cruise_speed: tuple[float, float] = (0.8, 2.0)
    horizontal_amplitude: tuple[float, float] = (0.3, 2.0)
    vertical_amplitude: tuple[float, float] = (0.2, 1.0)
    frequency: tuple[float, float] = (0.2, 1.2)
    n_components: int = 2
    max_wobble: float = 0.7
    name: str = field(default="multisine", init=False)

    def __post_init__(self) -> None:
        _tuple_fields(self, ("cruise_speed", "horizontal_amplitude", "vertical_amplitude", "frequency"))

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for a bad range, component count or wobble cap."""
        lo, _ = _range("cruise_speed", self.cruise_speed, 0.0)
        if lo <= 0:
            raise ConfigError("cruise_speed", f"must be > 0 (the tangent heading needs motion), got {lo:g}")
        for key in ("horizontal_amplitude", "vertical_amplitude", "frequency"):
            _range(key, getattr(self, key), 0.0)
        n = self.n_components
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError("n_components", f"must be an integer >= 1, got {n!r}")
        if not (isinstance(self.max_wobble, (int, float)) and 0.0 <= self.max_wobble < 1.0):
            raise ConfigError("max_wobble", f"must be in [0, 1), got {self.max_wobble!r}")

    def sample_params(self, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
        """Draw ``n`` flights: ``v0`` (3,), and per axis ``amplitude``, ``frequency``, ``phase`` (3, n_components)."""
        out = []
        m = int(self.n_components)
        for _ in range(n):
            speed = rng.uniform(*self.cruise_speed)
            direction = rng.uniform(-np.pi, np.pi)
            amp = np.concatenate([rng.uniform(*self.horizontal_amplitude, size=(2, m)),
                                  rng.uniform(*self.vertical_amplitude, size=(1, m))])
            freq = rng.uniform(*self.frequency, size=(3, m))
            phase = rng.uniform(0.0, 2.0 * np.pi, size=(3, m))
            # |horizontal sine velocity| <= hypot(sum |A w| over x, over y): cap it.
            wobble = np.hypot(*np.sum(np.abs(amp[:2] * freq[:2]), axis=1))
            cap = self.max_wobble * speed
            if wobble > cap:
                amp[:2] *= cap / wobble
            out.append({"v0": [speed * math.cos(direction), speed * math.sin(direction), 0.0],
                        "amplitude": amp.tolist(), "frequency": freq.tolist(), "phase": phase.tolist()})
        return out

    def flat_outputs(self, t: Array, flights: list[dict[str, Any]], duration: float) -> FlatOutputs:
        """Analytic position, velocity, acceleration, jerk and snap, each (K, N+1, 3)."""
        v0 = np.array([f["v0"] for f in flights])[:, None, :]                  # (K, 1, 3)
        amp, freq, phase = (np.array([f[k] for f in flights])[:, None]          # (K, 1, 3, m)
                            for k in ("amplitude", "frequency", "phase"))
        arg = freq * t[None, :, None, None] + phase                             # (K, N+1, 3, m)
        sin, cos = np.sin(arg), np.cos(arg)
        # d^k/dt^k of A sin(w t + phi) cycles sin, cos, -sin, -cos with a factor w^k.
        derivs = [sin, cos, -sin, -cos, sin]
        outs = [np.sum(amp * freq**k * d, axis=-1) for k, d in enumerate(derivs)]
        outs[0] = outs[0] + v0 * t[None, :, None]
        outs[1] = outs[1] + v0
        return FlatOutputs(*outs)


#: Registered families: frozen dataclasses whose fields are their parameter ranges. A family
#: defined elsewhere registers itself here and names its module in its option
#: (``conf/simulate/family/<name>.yaml``: ``family``, ``module``, ``params``).
TRAJECTORY_FAMILIES: Registry[type[TrajectoryFamily]] = Registry("trajectory family")
for _family_cls in (HelixFamily, LemniscateFamily, MultisineFamily):
    TRAJECTORY_FAMILIES.register(_family_cls.name, _family_cls)


def get_family(name: str, module: str | None = None) -> type[TrajectoryFamily]:
    """The trajectory family class registered as ``name`` (after importing ``module``, if given).

    Raises
    ------
    ConfigError
        Key ``family`` when ``name`` is not registered, ``module`` when it cannot be imported.
    """
    return TRAJECTORY_FAMILIES.get_entry(name, "family", module)


def _dot(a: Array, b: Array) -> Array:
    return np.einsum("...i,...i->...", a, b)[..., None]


def _sign_continuous(q: Array) -> Array:
    # q and -q are the same attitude; flip signs along time so consecutive reference quaternions
    # lie in the same hemisphere and the reference state has no jumps.
    flips = np.concatenate(
        [np.ones(q.shape[:-2] + (1,)), np.sign(_dot(q[..., 1:, :], q[..., :-1, :])[..., 0])], axis=-1
    )
    flips[flips == 0] = 1.0
    return q * np.cumprod(flips, axis=-1)[..., None]


def heading(flat: FlatOutputs, yaw_mode: str, t: ArrayLike | None = None, yaw0: ArrayLike | None = None,
            yaw_rate: ArrayLike | None = None) -> tuple[Array, Array, Array]:
    """Reference heading ``psi`` (rad) and its first two derivatives, each (K, N+1).

    ``"zero"``: ``psi = 0``. ``"constant"``: ``psi = yaw0``. ``"sweep"``: ``psi = yaw0 + yaw_rate t``
    (a slow constant turn). ``"tangent"``: the nose follows the horizontal velocity,
    ``psi = atan2(v_y, v_x)``, so ``psi_dot = (v_x a_y - v_y a_x) / s2`` and
    ``psi_ddot = (v_x j_y - v_y j_x) / s2 - 2 psi_dot (v_x a_x + v_y a_y) / s2`` with
    ``s2 = v_x^2 + v_y^2``; where the vehicle has no horizontal speed all three are 0.

    Parameters
    ----------
    flat
        Flat outputs, each (K, N+1, 3).
    yaw_mode
        One of :data:`YAW_MODES`.
    t
        (N+1,) time, s; needed by ``"sweep"``.
    yaw0, yaw_rate
        (K,) heading offset (rad) and turn rate (rad/s) of ``"constant"`` / ``"sweep"``; default 0.
    """
    if yaw_mode not in YAW_MODES:
        raise ConfigError("yaw_mode", f"unknown yaw mode {yaw_mode!r}; valid: {', '.join(YAW_MODES)}")
    v, a, j = flat.v, flat.a, flat.j
    shape = v.shape[:-1]
    if yaw_mode in ("zero", "constant", "sweep"):
        zeros = np.zeros(shape)
        if yaw_mode == "zero":
            return zeros, zeros.copy(), zeros.copy()
        offset = np.zeros(shape[0]) if yaw0 is None else np.asarray(yaw0, dtype=np.float64)
        rate = np.zeros(shape[0]) if yaw_mode == "constant" or yaw_rate is None else np.asarray(yaw_rate, dtype=np.float64)
        if yaw_mode == "sweep" and t is None:
            raise ValueError("heading: yaw_mode 'sweep' needs the time grid t")
        tt = np.zeros(shape[1]) if t is None else np.asarray(t, dtype=np.float64)
        psi = offset[:, None] + rate[:, None] * tt[None, :]
        return psi, np.broadcast_to(rate[:, None], shape).copy(), zeros
    speed2 = v[..., 0] ** 2 + v[..., 1] ** 2
    moving = speed2 > 1e-12
    psi = np.where(moving, np.arctan2(v[..., 1], v[..., 0]), 0.0)
    psi_dot = np.divide(v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0], speed2, out=np.zeros(shape), where=moving)
    psi_ddot = np.divide(
        v[..., 0] * j[..., 1] - v[..., 1] * j[..., 0] - 2.0 * psi_dot * (v[..., 0] * a[..., 0] + v[..., 1] * a[..., 1]),
        speed2,
        out=np.zeros(shape),
        where=moving,
    )
    return psi, psi_dot, psi_ddot


def _unit_with_derivatives(f: Array, f_dot: Array, f_ddot: Array) -> tuple[Array, Array, Array]:
    # n = f / |f| and its first two time derivatives, from differentiating n |f| = f twice:
    # n' = (f' - n (n.f')) / |f|,  n'' = (f'' - n (n'.f' + n.f'') - 2 n' (n.f')) / |f|.
    norm = np.linalg.norm(f, axis=-1, keepdims=True)
    n = f / norm
    n_dot = (f_dot - n * _dot(n, f_dot)) / norm
    n_ddot = (f_ddot - n * (_dot(n_dot, f_dot) + _dot(n, f_ddot)) - 2.0 * n_dot * _dot(n, f_dot)) / norm
    return n, n_dot, n_ddot


def reference_from_flat_outputs(
    t: Array,
    flat: FlatOutputs,
    psi: Array,
    psi_dot: Array,
    psi_ddot: Array,
    params: QuadrotorParams,
    describe: list[dict[str, Any]] | None = None,
) -> Reference:
    """Full reference state and feedforward thrusts from flat outputs (differential flatness).

    The thrust axis is ``b3 = (a + g e3) / |a + g e3|``; with the heading ``b1c = [cos psi, sin psi, 0]``,
    ``b2 = b3 x b1c / |b3 x b1c|`` and ``b1 = b2 x b3``, ``R = [b1 b2 b3]``. ``Rdot`` and ``Rddot``
    are differentiated analytically (jerk, snap and the heading derivatives), giving the body rates
    ``omega = vee(R^T Rdot)`` and angular acceleration ``omegadot = vee(R^T Rddot)``. The
    feedforward is the wrench that makes the model follow the reference exactly: total thrust
    ``m |a + g e3|`` and torque ``J omegadot + omega x J omega``.

    ``psi`` is a heading in this (Lee et al.) sense: the body x axis is ``b1c`` projected onto the
    plane normal to ``b3``. The ZYX Euler yaw of the result therefore differs from ``psi`` by a
    second-order tilt term (up to about 0.02 rad on the default helices).

    Parameters
    ----------
    t
        (N+1,) time grid, s.
    flat
        Position, velocity, acceleration, jerk, snap, each (K, N+1, 3).
    psi, psi_dot, psi_ddot
        (K, N+1) heading, rad, and its rate and acceleration, rad/s and rad/s^2.
    params
        Vehicle parameters (mass, gravity, inertia, mixer).
    describe
        Per-flight parameter dicts to carry along.

    Returns
    -------
    Reference
        Feedforward thrusts unclipped.

    Raises
    ------
    DataError
        If the thrust axis is undefined (commanded free fall) or parallel to the heading.
    """
    p, v, a, jerk, snap = (np.asarray(arr, dtype=np.float64) for arr in flat)
    force = a + np.array([0.0, 0.0, params.gravity])
    norm_f = np.linalg.norm(force, axis=-1, keepdims=True)
    if np.any(norm_f < 1e-9):
        raise DataError("reference commands free fall (a = -g e3): thrust axis undefined")
    b3, b3_dot, b3_ddot = _unit_with_derivatives(force, jerk, snap)

    cpsi, spsi = np.cos(psi), np.sin(psi)
    zero = np.zeros_like(psi)
    b1c = np.stack([cpsi, spsi, zero], axis=-1)
    side = np.stack([-spsi, cpsi, zero], axis=-1)  # d b1c / d psi
    b1c_dot = psi_dot[..., None] * side
    b1c_ddot = psi_ddot[..., None] * side - (psi_dot**2)[..., None] * b1c

    c = cross(b3, b1c)
    if np.any(np.linalg.norm(c, axis=-1) < 1e-9):
        raise DataError("reference thrust axis is parallel to the heading: attitude undefined")
    c_dot = cross(b3_dot, b1c) + cross(b3, b1c_dot)
    c_ddot = cross(b3_ddot, b1c) + 2.0 * cross(b3_dot, b1c_dot) + cross(b3, b1c_ddot)
    b2, b2_dot, b2_ddot = _unit_with_derivatives(c, c_dot, c_ddot)
    b1 = cross(b2, b3)
    b1_dot = cross(b2_dot, b3) + cross(b2, b3_dot)
    b1_ddot = cross(b2_ddot, b3) + 2.0 * cross(b2_dot, b3_dot) + cross(b2, b3_ddot)

    rot_t = np.swapaxes(np.stack([b1, b2, b3], axis=-1), -1, -2)
    omega = vee(rot_t @ np.stack([b1_dot, b2_dot, b3_dot], axis=-1))
    # d/dt (R^T Rdot) = Rdot^T Rdot + R^T Rddot; the first term is symmetric, so vee drops it.
    omega_dot = vee(rot_t @ np.stack([b1_ddot, b2_ddot, b3_ddot], axis=-1))

    quat = _sign_continuous(rotmat_to_quat(np.swapaxes(rot_t, -1, -2)))
    x = np.concatenate([p, v, quat, omega], axis=-1)

    inertia = np.array(params.inertia)
    torque = inertia * omega_dot + cross(omega, inertia * omega)
    wrench = np.concatenate([params.mass * norm_f, torque], axis=-1)
    u = wrench_to_thrusts(wrench, params)
    return Reference(
        t=np.asarray(t, dtype=np.float64), x=x, acc=a, jerk=jerk, u=u, describe=list(describe or [])
    )


def time_grid(duration: float, dt: float) -> Array:
    """Grid ``0, dt, ..., N dt`` (N+1,) with ``N = round(duration / dt)``, s.

    Raises
    ------
    ConfigError
        Key ``dt`` when it is not positive; key ``duration`` when it is not positive or shorter
        than one step.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError("dt", f"must be > 0, got {dt}")
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError("duration", f"must be > 0, got {duration}")
    n = int(round(duration / dt))
    if n < 1:
        raise ConfigError("duration", f"must cover at least one step dt = {dt}, got {duration}")
    return np.arange(n + 1) * dt


def sample_references(
    family_name: str,
    n: int,
    rng: np.random.Generator,
    duration: float = 30.0,
    dt: float = 0.01,
    params: QuadrotorParams | None = None,
    yaw_mode: str = "zero",
    sweep_rate: Sequence[float] = (0.1, 0.3),
    **ranges: ArrayLike,
) -> Reference:
    """Draw ``n`` random reference flights of a registered family.

    Parameters
    ----------
    family_name
        Registered family (:data:`TRAJECTORY_FAMILIES`).
    n
        Number of flights ``K``.
    rng
        Seeded generator; the only source of randomness. The path parameters are drawn first,
        then the heading's (``yaw0`` ~ U[-pi, pi), the sweep rate's magnitude ~ U(sweep_rate)
        with a random sign), so a yaw mode never changes the paths.
    duration
        Flight length ``T``, s (the grid has ``round(T / dt) + 1`` points).
    dt
        Grid spacing, s.
    params
        Vehicle parameters (default :class:`QuadrotorParams`).
    yaw_mode
        One of :data:`YAW_MODES` (see :func:`heading`); the paper does not say.
    sweep_rate
        ``(lo, hi)`` magnitude of the ``"sweep"`` turn rate, rad/s.
    **ranges
        Family parameter ranges overriding its defaults (``radius=(1, 5)``, ...).

    Returns
    -------
    Reference
        ``describe`` holds the family name, yaw mode, heading parameters (``yaw0`` rad,
        ``yaw_rate`` rad/s) and each flight's drawn path parameters.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ConfigError("n", f"must be an integer >= 0, got {n!r}")
    family = _family(family_name, ranges)
    draws = _draw(family, yaw_mode, sweep_rate, n, rng)
    return _build(family, yaw_mode, draws, duration, dt, params if params is not None else QuadrotorParams())


def _family(family_name: str, ranges: Mapping[str, Any]) -> TrajectoryFamily:
    family_cls = get_family(family_name)
    try:
        family = family_cls(**ranges)
    except TypeError:
        known = ", ".join(f for f in family_cls.__dataclass_fields__ if f != "name")
        unknown = ", ".join(sorted(set(ranges) - set(family_cls.__dataclass_fields__)))
        raise ConfigError(unknown or "family", f"not a {family_name} parameter; valid: {known}") from None
    family.validate()
    return family


def _draw(family: TrajectoryFamily, yaw_mode: str, sweep_rate: Sequence[float], n: int,
          rng: np.random.Generator) -> tuple[list[dict[str, Any]], Array, Array]:
    """``n`` flights' path parameters, then their heading offsets (rad) and turn rates (rad/s)."""
    if yaw_mode not in YAW_MODES:
        raise ConfigError("yaw_mode", f"unknown yaw mode {yaw_mode!r}; valid: {', '.join(YAW_MODES)}")
    rate_lo, rate_hi = _range("sweep_rate", sweep_rate, 0.0)
    flights = family.sample_params(n, rng)
    yaw0 = np.zeros(n)
    yaw_rate = np.zeros(n)
    if yaw_mode in ("constant", "sweep"):
        yaw0 = rng.uniform(-np.pi, np.pi, size=n)
    if yaw_mode == "sweep":
        yaw_rate = rng.uniform(rate_lo, rate_hi, size=n) * rng.choice([-1.0, 1.0], size=n)
    return flights, yaw0, yaw_rate


def _build(family: TrajectoryFamily, yaw_mode: str, draws: tuple[list[dict[str, Any]], Array, Array],
           duration: float, dt: float, params: QuadrotorParams) -> Reference:
    """The references of drawn flights, all in one vectorised flatness map."""
    flights, yaw0, yaw_rate = draws
    t = time_grid(duration, dt)
    flat = family.flat_outputs(t, flights, float(t[-1]))
    psi, psi_dot, psi_ddot = heading(flat, yaw_mode, t, yaw0, yaw_rate)
    describe = [{"family": family.name, "yaw_mode": yaw_mode, "yaw0": float(y0), "yaw_rate": float(yr), **f}
                for f, y0, yr in zip(flights, yaw0, yaw_rate)]
    return reference_from_flat_outputs(t, flat, psi, psi_dot, psi_ddot, params, describe)


def hover_reference(n: int, n_steps: int, dt: float, params: QuadrotorParams,
                    position: ArrayLike = (0.0, 0.0, 0.0), yaw: ArrayLike = 0.0) -> Reference:
    """``n`` references holding hover at ``position`` (m) for ``n_steps`` steps of ``dt`` s.

    ``yaw`` (rad) is one heading for all, or (n,) one per reference.
    """
    yaws = np.broadcast_to(np.asarray(yaw, dtype=np.float64), (n,))
    x = np.stack([hover_state(position, float(y)) for y in yaws]) if n else np.zeros((0, 13))
    return Reference(
        np.arange(n_steps + 1) * dt, np.broadcast_to(x[:, None], (n, n_steps + 1, x.shape[-1])),
        np.zeros((n, n_steps + 1, 3)), np.zeros((n, n_steps + 1, 3)),
        np.full((n, n_steps + 1, 4), params.hover_thrust),
        describe=[{"family": "hover", "position": [float(c) for c in x[i, :3]], "yaw": float(yaws[i])}
                  for i in range(n)],
    )


@dataclass(frozen=True)
class FlightCase:
    """``n`` flights of one named family configuration at one heading mode.

    Attributes
    ----------
    name
        The family configuration's name (``"fast_helix"``), as in the config and the labels.
    family
        Registered family it samples (:data:`TRAJECTORY_FAMILIES`, ``"helix"``).
    params
        Parameter ranges of the family.
    yaw_mode
        One of :data:`YAW_MODES`.
    n
        Number of flights.
    """

    name: str
    family: str
    params: Mapping[str, Any]
    yaw_mode: str
    n: int


def flight_cases(families: Mapping[str, Mapping[str, Any]], names: Sequence[str], yaw_modes: Sequence[str],
                 n_per_case: int, counts: Mapping[str, int] | None = None) -> list[FlightCase]:
    """The cross product ``names x yaw_modes`` as cases, ``counts[name]`` (else ``n_per_case``) flights each.

    Parameters
    ----------
    families
        Name -> ``{"family": registered family, "params": {range: [lo, hi], ...}}``, with
        ``"module"`` naming the module that registers a family defined outside the pipeline.
    names
        Family configuration names to use, keys of ``families``.
    yaw_modes
        Heading modes, each in :data:`YAW_MODES`.
    n_per_case
        Flights per case (>= 0).
    counts
        Optional name -> flights per heading mode for that family (the mixture's weights).

    Raises
    ------
    ConfigError
        Keys ``families``, ``yaw_modes``, ``n_per_case``, ``counts``: unknown names, repeats, negative
        counts; the family's own parameter key (``<name>.<param>``) for an invalid range.
    """
    counts = dict(counts or {})
    if isinstance(n_per_case, bool) or not isinstance(n_per_case, (int, np.integer)) or n_per_case < 0:
        raise ConfigError("n_per_case", f"must be an integer >= 0, got {n_per_case!r}")
    for key, what, values, valid in (("families", "family", names, list(families)),
                                     ("yaw_modes", "yaw mode", yaw_modes, list(YAW_MODES))):
        if isinstance(values, str) or not values:
            raise ConfigError(key, f"must be a non-empty list, got {values!r}")
        for v in values:
            if v not in valid:
                raise ConfigError(key, f"unknown {what} {v!r}; valid: {', '.join(valid)}")
        if len(set(values)) != len(values):
            raise ConfigError(key, f"lists a value twice: {list(values)}")
    for name, c in counts.items():
        if name not in names:
            raise ConfigError(f"counts.{name}", f"not one of the families used: {', '.join(names)}")
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0:
            raise ConfigError(f"counts.{name}", f"must be an integer >= 0, got {c!r}")
    cases = []
    for name in names:
        spec = families[name]
        family, params = spec.get("family"), dict(spec.get("params") or {})
        try:
            get_family(str(family), spec.get("module"))
        except ConfigError as err:
            raise err.prefixed(f"families.{name}") from None
        for mode in yaw_modes:
            cases.append(FlightCase(name, str(family), params, str(mode), int(counts.get(name, n_per_case))))
    return cases


def sample_flight_set(cases: Sequence[FlightCase], seed: int, stream: int, duration: float, dt: float,
                      params: QuadrotorParams, sweep_rate: Sequence[float] = (0.1, 0.3)) -> Reference:
    """The references of every case, flight ``i`` of a case drawn from its own seed stream.

    Flight ``i`` of case ``(name, yaw_mode)`` uses ``SeedSequence([seed, stream, crc32(name),
    YAW_MODES.index(yaw_mode), i])``: adding a case or more flights to a case never changes
    the flights already there (the paper's three held-out helices are the first three of any
    larger held-out helix set with the same seed).

    Returns
    -------
    Reference
        Flights in case order; ``describe`` per flight: ``family`` (the case name),
        ``generator`` (the registered family), ``yaw_mode``, ``yaw0``, ``yaw_rate`` and the
        drawn parameters.

    Raises
    ------
    ConfigError
        Key ``families.<name>.params.<param>`` for an invalid family parameter or range,
        ``yaw.sweep_rate`` for an invalid sweep range.
    """
    refs = []
    for case in cases:
        try:
            family = _family(case.family, case.params)
            draws = [_draw(family, case.yaw_mode, sweep_rate, 1, np.random.default_rng(np.random.SeedSequence(
                [int(seed), int(stream), zlib.crc32(case.name.encode()), YAW_MODES.index(case.yaw_mode), i])))
                for i in range(case.n)]
        except ConfigError as err:
            raise err.prefixed("yaw" if err.key == "sweep_rate" else f"families.{case.name}.params") from None
        if not draws:
            continue
        ref = _build(family, case.yaw_mode, ([d[0][0] for d in draws], np.concatenate([d[1] for d in draws]),
                                            np.concatenate([d[2] for d in draws])), duration, dt, params)
        ref.describe[:] = [{"family": case.name, "generator": case.family,
                            **{k: v for k, v in d.items() if k != "family"}} for d in ref.describe]
        refs.append(ref)
    t = time_grid(duration, dt)
    if not refs:
        empty = np.zeros((0, t.size))
        return Reference(t, empty[..., None].repeat(13, -1), *(empty[..., None].repeat(d, -1) for d in (3, 3, 4)))
    return Reference(t, *(np.concatenate([getattr(r, k) for r in refs]) for k in ("x", "acc", "jerk", "u")),
                     describe=[d for r in refs for d in r.describe])
