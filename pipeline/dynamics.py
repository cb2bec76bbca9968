"""Rigid-body quadrotor model of the paper (eq. 3d_quad_dynamics) and its RK4 discretisation.

The state layout is the one of :mod:`pipeline.state`. Everything is batched over ``K`` vehicles:
``x`` is (K, 13) and ``u`` (K, 4) motor thrusts in N; one call advances all vehicles.

Every term of the vector field is a sum of products of two state entries (quaternion times
quaternion for the thrust direction, quaternion times rate for the attitude kinematics, rate times
rate for the gyroscopic torque), scaled by inputs that are constant over an RK4 step. The
derivative is therefore evaluated as one gather of those products and one small matrix product,
which keeps a single vehicle cheap (few NumPy calls) and many vehicles vectorised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import ConfigError
from pipeline.state import INPUT_DIM, STATE_DIM

Array = NDArray[np.float64]

#: Vehicles per block in the batched kernels. Larger batches are processed block by block so
#: the temporaries stay small (cache-resident, and without the page faults of fresh large
#: allocations, which otherwise dominate); 1024 gave the best closed-loop throughput at
#: K = 1000-10000 on the 2-core development machine (512: -20 %, unblocked: -70 % at K = 10000).
VEHICLE_BLOCK = 1024


def vehicle_blocks(n_vehicles: int) -> list[slice]:
    """Consecutive slices of at most :data:`VEHICLE_BLOCK` vehicles covering ``range(n_vehicles)``."""
    return [slice(b, min(b + VEHICLE_BLOCK, n_vehicles)) for b in range(0, n_vehicles, VEHICLE_BLOCK)]


def _positive(key: str, value: float) -> None:
    if not math.isfinite(value):
        raise ConfigError(key, f"must be finite, got {value}")
    if not value > 0:
        raise ConfigError(key, f"must be > 0, got {value}")


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the vehicle (paper Table I).

    Attributes
    ----------
    mass
        Vehicle mass ``m`` in kg.
    inertia
        Diagonal of the inertia tensor ``(J_xx, J_yy, J_zz)`` in kg m^2.
    arm_length
        Distance ``l`` from the centre of mass to each motor axis in m.
    c_tau
        Rotor drag-torque constant in m (yaw torque per N of thrust). The paper leaves it out of
        Table I; 0.013 is the value of the data-driven MPC simulator (Torrente et al.) it cites.
    gravity
        Gravitational acceleration ``g`` in m/s^2 (acting along world -z).
    motor_thrust_min
        Lowest thrust a motor can produce, N.
    motor_thrust_max
        Highest thrust a motor can produce, N; ``None`` means ``m g / 2`` per motor, i.e. a total
        thrust-to-weight ratio of 2 (the paper gives no limit).
    """

    mass: float = 0.18
    inertia: tuple[float, float, float] = (2.5e-4, 2.32e-4, 3.738e-4)
    arm_length: float = 0.086
    c_tau: float = 0.013
    gravity: float = 9.81
    motor_thrust_min: float = 0.0
    motor_thrust_max: float | None = None

    def __post_init__(self) -> None:
        # Configs hand over lists (or OmegaConf ListConfig); a tuple keeps the instance hashable,
        # which the cached model tables rely on.
        raw = self.inertia if isinstance(self.inertia, Iterable) else (self.inertia,)
        try:
            inertia = tuple(float(v) for v in raw)
        except (TypeError, ValueError):
            raise ConfigError("inertia", f"must be 3 numbers (kg m^2), got {self.inertia!r}") from None
        object.__setattr__(self, "inertia", inertia)

    @property
    def hover_thrust(self) -> float:
        """Thrust per motor that balances gravity, ``m g / 4`` in N."""
        return self.mass * self.gravity / 4.0

    @property
    def thrust_max(self) -> float:
        """Resolved upper motor thrust limit in N (``m g / 2`` when unset)."""
        if self.motor_thrust_max is None:
            return self.mass * self.gravity / 2.0
        return float(self.motor_thrust_max)

    def validate(self) -> None:
        """Raise :class:`~pipeline.errors.ConfigError` (key = field name) for an invalid value."""
        _positive("mass", self.mass)
        if len(self.inertia) != 3 or not all(math.isfinite(j) and j > 0 for j in self.inertia):
            raise ConfigError(
                "inertia",
                f"must be positive definite (3 positive diagonal entries, kg m^2), got {list(self.inertia)}",
            )
        _positive("arm_length", self.arm_length)
        _positive("c_tau", self.c_tau)
        _positive("gravity", self.gravity)
        t_min = self.motor_thrust_min
        if not (math.isfinite(t_min) and t_min >= 0):
            raise ConfigError("motor_thrust_min", f"must be >= 0, got {t_min}")
        hover = self.hover_thrust
        if t_min >= hover:
            raise ConfigError(
                "motor_thrust_min", f"above hover thrust m g / 4 = {hover:.4g} N, got {t_min}"
            )
        t_max = self.thrust_max
        if not math.isfinite(t_max) or t_max <= t_min:
            raise ConfigError(
                "motor_thrust_max", f"must be finite and > motor_thrust_min = {t_min}, got {t_max}"
            )
        if t_max <= hover:
            raise ConfigError(
                "motor_thrust_max", f"below hover thrust m g / 4 = {hover:.4g} N, got {t_max}"
            )

    def to_dict(self) -> dict[str, float | list[float]]:
        """JSON-ready dict of the parameters, with the thrust limit resolved to a number."""
        return {
            "mass": float(self.mass),
            "inertia": [float(j) for j in self.inertia],
            "arm_length": float(self.arm_length),
            "c_tau": float(self.c_tau),
            "gravity": float(self.gravity),
            "motor_thrust_min": float(self.motor_thrust_min),
            "motor_thrust_max": self.thrust_max,
        }


def mixer_matrix(params: QuadrotorParams) -> Array:
    """Map from motor thrusts to body wrench, exactly the paper's mixing.

    ``[F, tau_x, tau_y, tau_z] = M @ [T0, T1, T2, T3]`` with ``F = sum T_i`` (N) and
    ``tau = [l(-T0-T1+T2+T3), l(-T0+T1+T2-T3), c_tau(-T0+T1-T2+T3)]`` (N m).

    Returns
    -------
    (4, 4) array.
    """
    l, c = params.arm_length, params.c_tau
    return np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [-l, -l, l, l],
            [-l, l, l, -l],
            [-c, c, -c, c],
        ]
    )


@lru_cache(maxsize=64)
def _mixer_inverse(params: QuadrotorParams) -> Array:
    # The rows of the mixer are mutually orthogonal with squared norms 4, 4l^2, 4l^2, 4c^2, so the
    # inverse is the scaled transpose; exact, with no linear solve.
    l, c = params.arm_length, params.c_tau
    inverse = mixer_matrix(params).T / (4.0 * np.array([1.0, l * l, l * l, c * c]))
    inverse.flags.writeable = False  # shared through the cache
    return inverse


def thrusts_to_wrench(thrusts: ArrayLike, params: QuadrotorParams) -> Array:
    """Body wrench ``[F (N), tau_x, tau_y, tau_z (N m)]`` (..., 4) of motor thrusts (..., 4) in N."""
    return np.asarray(thrusts, dtype=np.float64) @ mixer_matrix(params).T


def wrench_to_thrusts(wrench: ArrayLike, params: QuadrotorParams) -> Array:
    """Motor thrusts (..., 4) in N producing the body wrench ``[F, tau_x, tau_y, tau_z]`` (..., 4).

    No clipping: the result may lie outside the motor limits.
    """
    return np.asarray(wrench, dtype=np.float64) @ _mixer_inverse(params).T


class _Tables(NamedTuple):
    """Precomputed pieces of the vector field for one parameter set."""

    left: NDArray[np.intp]   # (P,) state index of each product's first factor
    right: NDArray[np.intp]  # (P,) state index of each product's second factor
    coef: Array              # (11, P) rows: q e3 q* (3), qdot (4), gyroscopic omegadot (3), |q|^2
    input_gain: Array        # (4, 4) thrusts -> [F/m, tau_x/J_xx, tau_y/J_yy, tau_z/J_zz]
    gravity: float


_QW, _QX, _QY, _QZ, _WX, _WY, _WZ = 6, 7, 8, 9, 10, 11, 12


@lru_cache(maxsize=64)
def _tables(params: QuadrotorParams) -> _Tables:
    jx, jy, jz = params.inertia
    # (row, i, j, coefficient): row += coefficient * x[i] * x[j].
    terms = [
        # Thrust direction R(q) e3 written as q e3 q* (paper: q_WB . T_B), and |q|^2: dividing by
        # it makes the field depend on the attitude only, also at the RK4 stage points, whose
        # quaternions are not exactly unit.
        (0, _QX, _QZ, 2.0), (0, _QW, _QY, 2.0),
        (1, _QY, _QZ, 2.0), (1, _QW, _QX, -2.0),
        (2, _QW, _QW, 1.0), (2, _QX, _QX, -1.0), (2, _QY, _QY, -1.0), (2, _QZ, _QZ, 1.0),
        (10, _QW, _QW, 1.0), (10, _QX, _QX, 1.0), (10, _QY, _QY, 1.0), (10, _QZ, _QZ, 1.0),
        # qdot = 0.5 q (x) [0, omega].
        (3, _QX, _WX, -0.5), (3, _QY, _WY, -0.5), (3, _QZ, _WZ, -0.5),
        (4, _QW, _WX, 0.5), (4, _QY, _WZ, 0.5), (4, _QZ, _WY, -0.5),
        (5, _QW, _WY, 0.5), (5, _QX, _WZ, -0.5), (5, _QZ, _WX, 0.5),
        (6, _QW, _WZ, 0.5), (6, _QX, _WY, 0.5), (6, _QY, _WX, -0.5),
        # -J^-1 (omega x J omega) for diagonal J.
        (7, _WY, _WZ, (jy - jz) / jx),
        (8, _WZ, _WX, (jz - jx) / jy),
        (9, _WX, _WY, (jx - jy) / jz),
    ]
    pairs = sorted({(i, j) for _, i, j, _ in terms})
    index = {pair: n for n, pair in enumerate(pairs)}
    coef = np.zeros((11, len(pairs)))
    for row, i, j, c in terms:
        coef[row, index[(i, j)]] += c
    gain = np.diag([1.0 / params.mass, 1.0 / jx, 1.0 / jy, 1.0 / jz]) @ mixer_matrix(params)
    return _Tables(
        left=np.array([i for i, _ in pairs], dtype=np.intp),
        right=np.array([j for _, j in pairs], dtype=np.intp),
        coef=coef,
        input_gain=gain,
        gravity=float(params.gravity),
    )


def _derivative_t(xt: Array, s: Array, tab: _Tables) -> Array:
    # Works in the transposed (13, K) layout so that every slice is a contiguous row of K values.
    lin = tab.coef @ (xt[tab.left] * xt[tab.right])
    out = np.empty((STATE_DIM, xt.shape[1]))
    out[0:3] = xt[3:6]
    np.multiply(lin[0:3], s[0] / lin[10], out=out[3:6])
    out[5] -= tab.gravity
    out[6:10] = lin[3:7]
    np.add(lin[7:10], s[1:4], out=out[10:13])
    return out


def state_derivative(x: ArrayLike, u: ArrayLike, params: QuadrotorParams) -> Array:
    """Continuous-time vector field ``xdot = f(x, u)`` of the paper's model.

    ``pdot = v``; ``vdot = R(q) [0, 0, sum T] / m + [0, 0, -g]``; ``qdot = 0.5 q (x) [0, omega]``;
    ``omegadot = J^-1 (tau - omega x J omega)`` with the wrench from :func:`mixer_matrix`.
    ``R(q)`` is that of ``q / |q|``, so a slightly non-unit quaternion tilts but does not scale
    the thrust.

    Parameters
    ----------
    x
        (K, 13) states (layout of :mod:`pipeline.state`).
    u
        (K, 4) motor thrusts, N.
    params
        Vehicle parameters.

    Returns
    -------
    (K, 13) state derivatives (m/s, m/s^2, 1/s, rad/s^2).
    """
    tab = _tables(params)
    xt = np.asarray(x, dtype=np.float64).reshape(-1, STATE_DIM).T
    s = tab.input_gain @ np.asarray(u, dtype=np.float64).reshape(-1, INPUT_DIM).T
    return _derivative_t(xt, s, tab).T


def rk4_step(x: ArrayLike, u: ArrayLike, params: QuadrotorParams, dt: float,
             drag: tuple[ArrayLike, ArrayLike] | None = None) -> Array:
    """Advance ``K`` vehicles by one classical Runge-Kutta-4 step of length ``dt``.

    The thrusts are held constant over the step (zero-order hold); the quaternion is renormalised
    afterwards so its norm does not drift over long flights. With ``drag = (d, wind)`` the
    vehicles also feel linear body drag ``-R diag(d) R^T (v - wind)`` (N, ``d`` (3,) in N / (m/s)
    along the body axes, ``wind`` (K, 3) m/s in the world frame, held over the step), evaluated
    at every stage of the integrator.

    Parameters
    ----------
    x
        (K, 13) states at the start of the step.
    u
        (K, 4) motor thrusts in N, held over the step.
    params
        Vehicle parameters.
    dt
        Step length in s.

    Returns
    -------
    (K, 13) states at the end of the step.
    """
    tab = _tables(params)
    xt = np.asarray(x, dtype=np.float64).reshape(-1, STATE_DIM).T
    s = tab.input_gain @ np.asarray(u, dtype=np.float64).reshape(-1, INPUT_DIM).T
    new = np.empty(xt.shape)
    if drag is None:
        for block in vehicle_blocks(xt.shape[1]):
            new[:, block] = _rk4_t(xt[:, block], s[:, block], tab, dt)
        return new.T
    gain = np.asarray(drag[0], dtype=np.float64).reshape(3, 1) / params.mass
    wind_t = np.asarray(drag[1], dtype=np.float64).reshape(-1, 3).T
    for block in vehicle_blocks(xt.shape[1]):
        field = _with_drag(tab, gain, wind_t[:, block])
        new[:, block] = _rk4_t(xt[:, block], s[:, block], tab, dt, field)
    return new.T


# R(q) entries are quadratic forms in q: R.flat = _ROT_COEF @ (q[_ROT_LEFT] * q[_ROT_RIGHT]), written
# homogeneously (w^2 + x^2 - y^2 - z^2 rather than 1 - 2 (y^2 + z^2)), exact for unit quaternions.
_ROT_LEFT = np.array([0, 1, 2, 3, 0, 0, 0, 1, 1, 2])
_ROT_RIGHT = np.array([0, 1, 2, 3, 1, 2, 3, 2, 3, 3])
_ROT_COEF = np.array(
    [
        # ww  xx   yy   zz   wx   wy   wz   xy   xz   yz
        [1.0, 1.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # R00
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -2.0, 2.0, 0.0, 0.0],  # R01
        [0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 2.0, 0.0],  # R02
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 2.0, 0.0, 0.0],  # R10
        [1.0, -1.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # R11
        [0.0, 0.0, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 2.0],  # R12
        [0.0, 0.0, 0.0, 0.0, 0.0, -2.0, 0.0, 0.0, 2.0, 0.0],  # R20
        [0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0],  # R21
        [1.0, -1.0, -1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # R22
    ]
)


def rotmat_t(q_t: Array) -> Array:
    """Rotation matrices (3, 3, K) of unit quaternions given component-major (4, K).

    Same matrices as :func:`pipeline.rotation.quat_to_rotmat` (for a non-unit ``q``: ``|q|^2``
    times those of ``q / |q|``), in the component-major layout of the batched kernels, from one
    product gather and one small matrix product.
    """
    return (_ROT_COEF @ (q_t[_ROT_LEFT] * q_t[_ROT_RIGHT])).reshape(3, 3, -1)


def _with_drag(tab: _Tables, gain: Array, wind_t: Array) -> Callable[[Array, Array, _Tables], Array]:
    """The vector field ``(xt, s, tab) -> xdot`` plus the drag acceleration ``-R diag(gain) R^T (v - wind)``."""
    def field(xt: Array, s: Array, tab: _Tables) -> Array:
        out = _derivative_t(xt, s, tab)
        q = xt[6:10]
        # R of q / |q| in the homogeneous quadratic form (the stage quaternions are not unit).
        rot = rotmat_t(q) / np.einsum("ik,ik->k", q, q)
        body = np.einsum("ijk,ik->jk", rot, xt[3:6] - wind_t)
        out[3:6] -= np.einsum("ijk,jk->ik", rot, gain * body)
        return out
    return field


def _rk4_t(xt: Array, s: Array, tab: _Tables, dt: float,
           field: Callable[[Array, Array, _Tables], Array] = _derivative_t) -> Array:
    half = 0.5 * dt
    k1 = field(xt, s, tab)
    k2 = field(xt + half * k1, s, tab)
    k3 = field(xt + half * k2, s, tab)
    k4 = field(xt + dt * k3, s, tab)
    k2 += k3
    k2 *= 2.0
    k2 += k1
    k2 += k4
    new = xt + (dt / 6.0) * k2
    new[6:10] /= np.sqrt(np.einsum("ik,ik->k", new[6:10], new[6:10]))
    return new


_CYCLE_1 = np.array([1, 2, 0])
_CYCLE_2 = np.array([2, 0, 1])


def cross(a: ArrayLike, b: ArrayLike, axis: int = -1) -> Array:
    """Cross product ``a x b`` of 3-vectors laid along ``axis`` (same shapes, or broadcastable).

    Same result as ``np.cross`` at a fraction of its per-call overhead, which dominates the
    single-vehicle control loop.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lead = (slice(None),) * (axis % a.ndim)
    i1, i2 = lead + (_CYCLE_1,), lead + (_CYCLE_2,)
    return a[i1] * b[i2] - a[i2] * b[i1]


def hover_state(position: ArrayLike = (0.0, 0.0, 0.0), yaw: float = 0.0) -> Array:
    """Level hover state (13,) at ``position`` (m, world) with heading ``yaw`` (rad), at rest."""
    x = np.zeros(STATE_DIM)
    x[0:3] = np.asarray(position, dtype=np.float64)
    x[6] = math.cos(0.5 * yaw)
    x[9] = math.sin(0.5 * yaw)
    return x
