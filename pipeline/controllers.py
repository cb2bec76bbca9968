"""Tracking controllers (data collection and baselines) and the optional input excitation.

Every controller follows :class:`Controller`: ``reset(n_vehicles)`` before a flight, then one
call per time step ``u = controller(x, ref)`` with ``x`` (K, 13) states and ``ref`` a
:class:`~pipeline.trajectories.ReferenceSample`, returning (K, 4) motor thrusts in N already
clipped to the motor limits. All vehicles of a batch are handled in one vectorised call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.controller_registry import Controller, ControllerContext, register
from pipeline.dynamics import QuadrotorParams, cross, mixer_matrix, rotmat_t, vehicle_blocks, wrench_to_thrusts
from pipeline.errors import ConfigError
from pipeline.metrics import wrap_angle
from pipeline.rotation import quat_to_euler
from pipeline.state import INPUT_DIM
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

EXCITATION_DISTRIBUTIONS: tuple[str, ...] = ("uniform", "gaussian")


def start_flight(controller: Controller, reference: Reference) -> None:
    """``controller.reset(K)`` for the ``K`` flights of ``reference``; a controller that plans
    over the reference ahead (:class:`~pipeline.mpc.KoopmanMPC`) also gets it, through its
    ``preview(reference)`` method."""
    controller.reset(reference.n_flights)
    preview = getattr(controller, "preview", None)
    if preview is not None:
        preview(reference)


def clip_thrusts(u: Array, params: QuadrotorParams) -> Array:
    """Clip motor thrusts (..., 4) to ``[motor_thrust_min, thrust_max]`` N, in one new array."""
    u = np.maximum(u, params.motor_thrust_min)
    return np.minimum(u, params.thrust_max, out=u)


# Flat (row-major) indices of (R21, R02, R10) and (R12, R20, R01): vee of the skew part of R is
# half their difference.
_SKEW_PLUS = np.array([7, 2, 3])
_SKEW_MINUS = np.array([5, 6, 1])


def _require(key: str, value: float, *, allow_zero: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ConfigError(key, f"must be {'>=' if allow_zero else '>'} 0, got {value}")


class GeometricPD:
    """Geometric PD tracking controller on SE(3) (Lee, Leok and McClamroch, 2010).

    The translational loop commands the force ``F = -k_p e_p - k_v e_v + m g e3 + m a_ref``; the
    thrust is its projection on the body z axis. The desired attitude ``Rc`` aligns the body z axis
    with ``F`` and keeps the reference heading (its body x axis); the attitude loop applies
    ``tau = -K_R e_R - K_w e_w + w x J w - J (w x w_c - wdot_c)`` with ``e_R = vee(Rc^T R)`` (skew
    part), ``e_w = w - w_c``, ``w_c = R^T Rc w_ref`` and ``wdot_c = R^T Rc wdot_ref``. The
    reference angular acceleration ``wdot_ref`` is recovered from the feedforward thrusts
    ``ref.u`` (whose torque is ``J wdot_ref + w_ref x J w_ref``), so on the reference the command
    equals the exact feedforward.

    Gains come from a natural frequency and damping ratio per loop so their meaning does not
    depend on the vehicle: ``k_p = m wn^2``, ``k_v = 2 zeta m wn`` (per axis),
    ``K_R = J wn^2``, ``K_w = 2 zeta J wn`` (diagonal).

    Parameters
    ----------
    params
        Vehicle parameters.
    position_omega_n
        Translational natural frequency, rad/s.
    position_zeta
        Translational damping ratio.
    attitude_omega_n
        Attitude natural frequency, rad/s.
    attitude_zeta
        Attitude damping ratio.
    """

    def __init__(
        self,
        params: QuadrotorParams,
        position_omega_n: float = 2.0,
        position_zeta: float = 1.0,
        attitude_omega_n: float = 25.0,
        attitude_zeta: float = 0.9,
    ) -> None:
        self.params = params
        self.position_omega_n = float(position_omega_n)
        self.position_zeta = float(position_zeta)
        self.attitude_omega_n = float(attitude_omega_n)
        self.attitude_zeta = float(attitude_zeta)
        inertia = np.array(params.inertia)[:, None]  # column: per-axis factors on (3, K) arrays
        self._kp = params.mass * self.position_omega_n**2
        self._kv = 2.0 * self.position_zeta * params.mass * self.position_omega_n
        self._k_r = inertia * self.attitude_omega_n**2
        self._k_w = 2.0 * self.attitude_zeta * inertia * self.attitude_omega_n
        self._inertia = inertia
        self._mixer = mixer_matrix(params)
        self._mixer_inv = wrench_to_thrusts(np.eye(4), params).T

    def validate(self) -> None:
        """Raise ConfigError (key = parameter name) for a non-positive frequency or damping."""
        _require("position_omega_n", self.position_omega_n)
        _require("position_zeta", self.position_zeta)
        _require("attitude_omega_n", self.attitude_omega_n)
        _require("attitude_zeta", self.attitude_zeta)

    def gains(self) -> dict[str, float | list[float]]:
        """JSON-ready design parameters and the resulting gains (SI units)."""
        return {
            "type": "geometric_pd",
            "position_omega_n": self.position_omega_n,
            "position_zeta": self.position_zeta,
            "attitude_omega_n": self.attitude_omega_n,
            "attitude_zeta": self.attitude_zeta,
            "k_p": self._kp,
            "k_v": self._kv,
            "K_R": self._k_r[:, 0].tolist(),
            "K_omega": self._k_w[:, 0].tolist(),
        }

    def reset(self, n_vehicles: int) -> None:
        """Stateless: nothing to reset."""

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        """Motor thrusts (K, 4), N, clipped to the motor limits, for states ``x`` (K, 13)."""
        blocks = vehicle_blocks(x.shape[0])
        if len(blocks) == 1:
            return self._command(x, ref)
        u = np.empty((x.shape[0], INPUT_DIM), order="F")
        for b in blocks:
            u[b] = self._command(x[b], ReferenceSample(ref.x[b], ref.acc[b], ref.u[b]))
        return u

    def _command(self, x: Array, ref: ReferenceSample) -> Array:
        # Component-major (3, K) layout throughout: every operation runs over K contiguous
        # values (with the (13, K) layout of the simulator and of ReferenceSample).
        n = x.shape[0]
        xt, rt = x.T, ref.x.T
        force = self._kp * (rt[0:3] - xt[0:3]) + self._kv * (rt[3:6] - xt[3:6])
        force += self.params.mass * ref.acc.T
        force[2] += self.params.mass * self.params.gravity
        # One conversion for the vehicle and the reference attitudes together.
        rots = rotmat_t(np.concatenate([xt[6:10], rt[6:10]], axis=1))
        rot = rots[:, :, :n]  # rot[i, j, k] = R_k[i, j]
        thrust = np.einsum("ik,ik->k", force, rot[:, 2])

        b3c = force / np.sqrt(np.einsum("ik,ik->k", force, force))
        b2c = cross(b3c, rots[:, 0, n:], axis=0)  # heading: the reference body x axis
        b2c /= np.sqrt(np.einsum("ik,ik->k", b2c, b2c))
        rot_c = np.stack([cross(b2c, b3c, axis=0), b2c, b3c], axis=1)

        rel = np.einsum("ijk,ilk->jlk", rot_c, rot)  # Rc^T R
        rel_flat = rel.reshape(9, -1)
        e_r = 0.5 * (rel_flat[_SKEW_PLUS] - rel_flat[_SKEW_MINUS])
        omega, omega_r = xt[10:13], rt[10:13]
        torque_r = self._mixer[1:4] @ ref.u.T
        omega_dot_r = (torque_r - cross(omega_r, self._inertia * omega_r, axis=0)) / self._inertia
        # w_c and wdot_c: the reference rates expressed in the current body frame (rel^T = R^T Rc).
        w_c, w_dot_c = np.einsum("jlk,jmk->mlk", rel, np.stack([omega_r, omega_dot_r], axis=1))
        torque = (cross(omega, self._inertia * omega, axis=0) - self._k_r * e_r - self._k_w * (omega - w_c)
                  - self._inertia * (cross(omega, w_c, axis=0) - w_dot_c))
        wrench = np.concatenate([thrust[None], torque])
        return clip_thrusts((self._mixer_inv @ wrench).T, self.params)


class CascadedPID:
    """Textbook cascaded PID (Luukkonen 2011; Mahony et al. 2012): the paper's baseline.

    Outer loop, per world axis: ``a_des = a_ref + kp e_p + ki int(e_p) + kd e_v`` with
    ``e = reference - state``; the integral is clamped to ``position_integral_limit`` (anti-windup).
    The force ``m (a_des + g e3)`` gives the desired roll and pitch (exact inversion for the
    reference yaw, each clamped to ``max_tilt``) and, projected on the body z axis, the thrust.
    Inner loop, per Euler angle: ``tau = J (kp e_eta + ki int(e_eta) + kd (w_ref - w))`` with the
    yaw error wrapped to [-pi, pi) and the integral clamped to ``attitude_integral_limit``.

    The default gains put the outer loop's poles near 2 rad/s (kp = kd = 4, slow integral) and
    the inner loop's at 20 rad/s with damping 0.9, ten times faster, which flies the default
    helices with millimetre errors after the transient.

    Parameters
    ----------
    params
        Vehicle parameters.
    dt
        Control period, s (one call per period advances the integrators).
    position_kp, position_ki, position_kd
        Outer-loop gains, 1/s^2, 1/s^3, 1/s.
    attitude_kp, attitude_ki, attitude_kd
        Inner-loop gains (per unit inertia), 1/s^2, 1/s^3, 1/s.
    position_integral_limit
        Bound on each integrated position error, m s.
    attitude_integral_limit
        Bound on each integrated angle error, rad s.
    max_tilt
        Bound on the desired roll and pitch, rad.
    """

    def __init__(
        self,
        params: QuadrotorParams,
        dt: float,
        position_kp: float = 4.0,
        position_ki: float = 0.5,
        position_kd: float = 4.0,
        attitude_kp: float = 400.0,
        attitude_ki: float = 20.0,
        attitude_kd: float = 36.0,
        position_integral_limit: float = 2.0,
        attitude_integral_limit: float = 0.2,
        max_tilt: float = 0.7,
    ) -> None:
        self.params = params
        self.dt = float(dt)
        self.position_kp = float(position_kp)
        self.position_ki = float(position_ki)
        self.position_kd = float(position_kd)
        self.attitude_kp = float(attitude_kp)
        self.attitude_ki = float(attitude_ki)
        self.attitude_kd = float(attitude_kd)
        self.position_integral_limit = float(position_integral_limit)
        self.attitude_integral_limit = float(attitude_integral_limit)
        self.max_tilt = float(max_tilt)
        self._inertia = np.array(params.inertia)
        self._int_p = np.zeros((0, 3))
        self._int_eta = np.zeros((0, 3))

    def validate(self) -> None:
        """Raise ConfigError (key = parameter name) for an out-of-range gain or limit."""
        _require("dt", self.dt)
        for key in ("position_kp", "position_kd", "attitude_kp", "attitude_kd",
                    "position_integral_limit", "attitude_integral_limit"):
            _require(key, getattr(self, key))
        _require("position_ki", self.position_ki, allow_zero=True)
        _require("attitude_ki", self.attitude_ki, allow_zero=True)
        if not (0.0 < self.max_tilt < 0.5 * np.pi):
            raise ConfigError("max_tilt", f"must be in (0, pi/2) rad, got {self.max_tilt}")

    def gains(self) -> dict[str, float | str]:
        """JSON-ready gains and limits."""
        return {
            "type": "cascaded_pid",
            "dt": self.dt,
            "position_kp": self.position_kp,
            "position_ki": self.position_ki,
            "position_kd": self.position_kd,
            "attitude_kp": self.attitude_kp,
            "attitude_ki": self.attitude_ki,
            "attitude_kd": self.attitude_kd,
            "position_integral_limit": self.position_integral_limit,
            "attitude_integral_limit": self.attitude_integral_limit,
            "max_tilt": self.max_tilt,
        }

    def reset(self, n_vehicles: int) -> None:
        """Zero both integrators for ``n_vehicles`` flights."""
        self._int_p = np.zeros((n_vehicles, 3))
        self._int_eta = np.zeros((n_vehicles, 3))

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        """Motor thrusts (K, 4), N, clipped to the motor limits; advances the integrators by ``dt``."""
        if self._int_p.shape[0] != x.shape[0]:
            raise ValueError(f"CascadedPID was reset for {self._int_p.shape[0]} vehicles, got {x.shape[0]}")
        p = self.params
        xr = ref.x
        e_p = xr[:, 0:3] - x[:, 0:3]
        lim = self.position_integral_limit
        self._int_p = np.clip(self._int_p + e_p * self.dt, -lim, lim)
        acc = (ref.acc + self.position_kp * e_p + self.position_kd * (xr[:, 3:6] - x[:, 3:6])
               + self.position_ki * self._int_p)
        force = p.mass * acc
        force[:, 2] += p.mass * p.gravity

        n = x.shape[0]
        euler = quat_to_euler(np.concatenate([x[:, 6:10], xr[:, 6:10]]))  # vehicle, then reference
        yaw_d = euler[n:, 2]
        c, s = np.cos(yaw_d), np.sin(yaw_d)
        fx = c * force[:, 0] + s * force[:, 1]
        fy = -s * force[:, 0] + c * force[:, 1]
        pitch_d = np.arctan2(fx, force[:, 2])
        roll_d = np.arctan2(-fy, np.hypot(fx, force[:, 2]))
        tilt = self.max_tilt
        euler_d = np.stack([np.clip(roll_d, -tilt, tilt), np.clip(pitch_d, -tilt, tilt), yaw_d], axis=1)

        thrust = np.einsum("ik,ik->k", force.T, rotmat_t(x[:, 6:10].T)[:, 2])
        e_eta = wrap_angle(euler_d - euler[:n])
        lim = self.attitude_integral_limit
        self._int_eta = np.clip(self._int_eta + e_eta * self.dt, -lim, lim)
        ang_acc = (self.attitude_kp * e_eta + self.attitude_ki * self._int_eta
                   + self.attitude_kd * (xr[:, 10:13] - x[:, 10:13]))
        wrench = np.concatenate([thrust[:, None], self._inertia * ang_acc], axis=1)
        return clip_thrusts(wrench_to_thrusts(wrench, p), p)


def _check_pid(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    # The control period is the flights' dt, known once they are read; any positive value
    # checks the gains.
    CascadedPID(params, 1.0, **cfg).validate()


@register("pid", check=_check_pid)
def _build_pid(cfg: Mapping[str, Any], ctx: ControllerContext) -> CascadedPID:
    return CascadedPID(ctx.params, ctx.dt, **cfg)


def _check_geometric_pd(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    GeometricPD(params, **cfg).validate()


@register("geometric_pd", check=_check_geometric_pd)
def _build_geometric_pd(cfg: Mapping[str, Any], ctx: ControllerContext) -> GeometricPD:
    return GeometricPD(ctx.params, **cfg)


@dataclass(frozen=True)
class Excitation:
    """Zero-mean input dither added to the motor commands to enrich the training data.

    Attributes
    ----------
    amplitude
        Half-width of the uniform distribution, or standard deviation of the Gaussian, N per
        motor; 0 switches the excitation off.
    hold_steps
        Each draw is held for this many time steps (piecewise constant).
    distribution
        ``"uniform"`` or ``"gaussian"``.
    """

    amplitude: float = 0.0
    hold_steps: int = 1
    distribution: str = "uniform"

    @property
    def enabled(self) -> bool:
        """Whether the excitation adds anything."""
        return self.amplitude > 0

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for a negative amplitude, bad hold or distribution."""
        _require("amplitude", self.amplitude, allow_zero=True)
        if isinstance(self.hold_steps, bool) or int(self.hold_steps) != self.hold_steps or self.hold_steps < 1:
            raise ConfigError("hold_steps", f"must be an integer >= 1, got {self.hold_steps}")
        if self.distribution not in EXCITATION_DISTRIBUTIONS:
            raise ConfigError(
                "distribution",
                f"unknown distribution {self.distribution!r}; valid: {', '.join(EXCITATION_DISTRIBUTIONS)}",
            )

    def sample(self, n_vehicles: int, n_steps: int, rng: np.random.Generator) -> Array:
        """Dither sequence (K, N, 4) in N, independent per vehicle and motor, zero mean."""
        if not self.enabled:
            return np.zeros((n_vehicles, n_steps, INPUT_DIM))
        hold = int(self.hold_steps)
        shape = (n_vehicles, -(-n_steps // hold), INPUT_DIM)
        if self.distribution == "uniform":
            draws = rng.uniform(-self.amplitude, self.amplitude, size=shape)
        else:
            draws = rng.normal(0.0, self.amplitude, size=shape)
        return np.repeat(draws, hold, axis=1)[:, :n_steps]
