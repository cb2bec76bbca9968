"""LQR controllers that fly the nonlinear simulator: Koopman-LQR and the local (hover) LQR.

Both follow :class:`~pipeline.controllers.Controller` and track a full-state reference with its
feedforward thrusts: ``u = u_ref - K (error)``, clipped to the motor limits.

- :class:`KoopmanLQR` acts on the lifted deviation ``Xi(x) - Xi(x_ref)`` with the gain designed
  on the identified lifted model (paper, section "LQR Meets Koopman Linearization").
- :class:`LocalLQR` acts on the 12-dimensional error state with the gain designed on the
  Jacobian of the true RK4 map at hover: the local linearisation the paper argues against.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.control_design import PHYSICAL_DIM, dlqr, physical_state_map
from pipeline.controller_registry import ControllerContext, no_parameters, register
from pipeline.controllers import clip_thrusts
from pipeline.dynamics import QuadrotorParams, hover_state, rk4_step
from pipeline.errors import ConfigError, ModelError
from pipeline.observables import Lifting, _heading_twist, _yaw_rotation, to_frame
from pipeline.rotation import axis_angle_to_quat, quat_conjugate, quat_multiply
from pipeline.state import ANGULAR_VELOCITY, INPUT_DIM, POSITION, QUATERNION, VELOCITY
from pipeline.targets import feedforward_only, model_fed
from pipeline.trajectories import ReferenceSample

Array = NDArray[np.float64]


def align_quaternions(x: Array, x_ref: Array) -> Array:
    """``x`` (K, 13) with each quaternion sign-flipped onto the hemisphere of ``x_ref``'s.

    ``q`` and ``-q`` are the same attitude, but the observables and the error state are not
    sign-invariant; without this a vehicle whose quaternion crossed to the other hemisphere
    would be driven a full turn around.
    """
    flip = np.einsum("ki,ki->k", x[:, QUATERNION], x_ref[:, QUATERNION]) < 0
    if not flip.any():
        return x
    out = x.copy()
    out[flip, QUATERNION] *= -1.0
    return out


def state_error(x: Array, x_ref: Array) -> Array:
    """Error state (K, 12) ``[dp (m), dv (m/s), dtheta (rad), domega (rad/s)]`` of ``x`` from ``x_ref``.

    ``dtheta = 2 vec(q_ref^* (x) q)`` is the body-frame rotation vector of the attitude error to
    first order (the same attitude error that :func:`pipeline.control_design.physical_state_map`
    weights in the lifted space).
    """
    x = align_quaternions(x, x_ref)
    q_err = quat_multiply(quat_conjugate(x_ref[:, QUATERNION]), x[:, QUATERNION])
    return np.concatenate(
        [x[:, POSITION] - x_ref[:, POSITION], x[:, VELOCITY] - x_ref[:, VELOCITY],
         2.0 * q_err[:, 1:], x[:, ANGULAR_VELOCITY] - x_ref[:, ANGULAR_VELOCITY]], axis=1)


def perturb(x0: Array, e: Array) -> Array:
    """States (K, 13) at errors ``e`` (K, 12) from ``x0`` (13,) or (K, 13); inverse of :func:`state_error`."""
    e = np.atleast_2d(e)
    x = np.array(np.broadcast_to(x0, (e.shape[0], x0.shape[-1])), dtype=np.float64)
    x[:, POSITION] += e[:, 0:3]
    x[:, VELOCITY] += e[:, 3:6]
    angle = np.linalg.norm(e[:, 6:9], axis=1)
    axis = np.where(angle[:, None] > 0, e[:, 6:9] / np.maximum(angle, 1e-300)[:, None], [1.0, 0, 0])
    x[:, QUATERNION] = quat_multiply(x[:, QUATERNION], axis_angle_to_quat(axis, angle))
    x[:, ANGULAR_VELOCITY] += e[:, 9:12]
    return x


def sample_offsets(rng: np.random.Generator, n: int, position: float, velocity: float,
                   attitude: float, angular_velocity: float) -> Array:
    """Random error states (n, 12): each block a uniform direction with magnitude ~ U(0, bound).

    Bounds: ``position`` m, ``velocity`` m/s, ``attitude`` rad (rotation angle about a random
    axis), ``angular_velocity`` rad/s.
    """
    out = np.empty((n, PHYSICAL_DIM))
    for block, bound in enumerate((position, velocity, attitude, angular_velocity)):
        direction = rng.normal(size=(n, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        out[:, 3 * block: 3 * block + 3] = direction * rng.uniform(0.0, bound, size=(n, 1))
    return out


def linearize_at_hover(step_map: Callable[[Array, Array], Array], u0: Array, step: float = 1e-6,
                       *, from_successor: bool = False) -> tuple[Array, Array]:
    """Discrete Jacobians ``(A (12, 12), B (12, 4))`` of a one-step map at level hover (heading 0),
    in error coordinates (:func:`state_error`).

    Central differences of ``step_map(x (K, 13), u (K, 4)) -> (K, 13)`` about ``x = hover``,
    ``u = u0`` (4,); ``step`` is the perturbation of each coordinate. The errors of the
    perturbed successors are taken from hover, or with ``from_successor`` from the successor of
    hover itself (a map that holds hover only to a residual, as an identified model does).
    """
    x0 = hover_state()
    eye = np.eye(PHYSICAL_DIM) * step
    x_pm = perturb(x0, np.concatenate([eye, -eye]))
    centre = step_map(x0[None], u0[None]) if from_successor else x0[None]
    nxt = step_map(x_pm, np.repeat(u0[None], 2 * PHYSICAL_DIM, axis=0))
    err = state_error(nxt, np.repeat(centre, 2 * PHYSICAL_DIM, axis=0))
    A = (err[:PHYSICAL_DIM] - err[PHYSICAL_DIM:]).T / (2 * step)
    du = np.eye(INPUT_DIM) * step
    nxt_u = step_map(np.repeat(x0[None], 2 * INPUT_DIM, axis=0), np.concatenate([u0 + du, u0 - du]))
    err_u = state_error(nxt_u, np.repeat(centre, 2 * INPUT_DIM, axis=0))
    B = (err_u[:INPUT_DIM] - err_u[INPUT_DIM:]).T / (2 * step)
    return A, B


def hover_linearization(params: QuadrotorParams, dt: float, step: float = 1e-6) -> tuple[Array, Array]:
    """Discrete Jacobians ``(A (12, 12), B (12, 4))`` of the RK4 map at hover, in error coordinates.

    :func:`linearize_at_hover` of :func:`pipeline.dynamics.rk4_step` (the map the simulator
    applies) about ``u = m g / 4``.
    """
    return linearize_at_hover(lambda x, u: rk4_step(x, u, params, dt),
                              np.full(INPUT_DIM, params.hover_thrust), step)


#: Disturbance channels of the offset-free controllers and estimators, three components each:
#: ``force`` a centre-of-mass acceleration (world frame, m/s^2), ``torque`` an angular
#: acceleration (body frame, rad/s^2), ``position`` and ``attitude`` what the model gets wrong in
#: its kinematic rows, as a velocity (world frame, m/s) and a rate (body frame, rad/s). With all
#: four there are as many disturbances as measured error components, which makes the filter's
#: steady-state innovation zero and so the tracking offset-free whatever the model's error
#: (Pannocchia and Rawlings 2003); with force and torque alone the estimate is biased wherever
#: the model is wrong at a steady state (measured: docs/estimation.md).
DISTURBANCE_CHANNELS: tuple[str, ...] = ("force", "torque", "position", "attitude")
#: The channels given in the world frame (the others are in the body frame).
WORLD_FRAME_CHANNELS: tuple[str, ...] = ("force", "position")
#: Error-state components a steady-state target holds at the reference: position and yaw (as
#: many as there are motors; the tilt is free, so that thrust can lean into a constant force).
TRACKED_COMPONENTS: tuple[int, ...] = (0, 1, 2, 8)


def disturbance_matrix(dt: float, channels: tuple[str, ...] = DISTURBANCE_CHANNELS) -> Array:
    """``E`` (12, 3 c): how constant disturbances of ``channels`` move the error state in one step.

    ``force`` (acceleration ``a``): ``dp = dt^2 / 2 a``, ``dv = dt a``; ``torque`` (angular
    acceleration ``alpha``): ``dtheta = dt^2 / 2 alpha``, ``domega = dt alpha``; ``position``
    (velocity ``b``): ``dp = dt b``; ``attitude`` (rate ``c``): ``dtheta = dt c``.
    """
    blocks = []
    for ch in channels:
        col = np.zeros((PHYSICAL_DIM, 3))
        first = {"force": 0, "torque": 6, "position": 0, "attitude": 6}[ch]
        if ch in ("force", "torque"):
            col[first:first + 3] = 0.5 * dt * dt * np.eye(3)
            col[first + 3:first + 6] = dt * np.eye(3)
        else:
            col[first:first + 3] = dt * np.eye(3)
        blocks.append(col)
    return np.hstack(blocks) if blocks else np.zeros((PHYSICAL_DIM, 0))


def rotate_disturbance(d: Array, rot: Array, to_world: bool) -> Array:
    """``d`` (K, 3 c) over all of :data:`DISTURBANCE_CHANNELS` with its world-frame channels turned
    by ``rot`` (K, 3, 3) (frame -> world) into the world (``to_world``) or into the frame."""
    out = d.copy()
    spec = "kij,kj->ki" if to_world else "kji,kj->ki"
    for ch in WORLD_FRAME_CHANNELS:
        i = 3 * DISTURBANCE_CHANNELS.index(ch)
        out[:, i:i + 3] = np.einsum(spec, rot, d[:, i:i + 3])
    return out


class DisturbanceTarget:
    """Steady-state targets of an offset-free controller for a disturbance estimate.

    In the design coordinates ``xi = T (z - z_ref)``, ``v = u - u_ref``, a constant disturbance
    ``d`` (12,) (:data:`DISTURBANCE_CHANNELS`) enters the model as ``xi+ = A xi + B v + B_d d`` with
    ``B_d = T J E``: ``E`` from :func:`disturbance_matrix`, ``J`` the lifting's Jacobian at
    hover (:func:`lifting_jacobian_at_hover`). The target ``(xi_s, v_s)`` is the model's steady
    state with the tracked components (:data:`TRACKED_COMPONENTS`) and the quaternion's scalar
    part on the reference (``H xi_s = 0``; Muske and Badgwell 2002):

        [[A - I, B], [H, 0]] [xi_s; v_s] = [-B_d d; 0],

    linear in ``d``, so solved once for a basis: ``xi_s = M_x d``, ``v_s = M_u d``. The world-frame
    acceleration is turned into the frame of the reference heading first (a heading-frame model).

    Parameters
    ----------
    lifting
        The controllers' lifting.
    A, B : (n, n), (n, 4)
        Design model.
    T : (n, p)
        Design coordinates.
    C : (13, p)
        The model's state selection ``x = C z``.
    dt
        Control period, s.
    unit_quaternion
        Correct the target's quaternion scalar part for unit norm (a vehicle); False for a
        linear system whose quaternion coordinates are free.

    Raises
    ------
    ModelError
        The model has no steady state that holds the tracked components for some disturbance
        (the target system is singular).
    """

    def __init__(self, lifting: Lifting, A: ArrayLike, B: ArrayLike, T: ArrayLike, C: ArrayLike, dt: float,
                 unit_quaternion: bool = True) -> None:
        self.unit_quaternion = unit_quaternion
        A, B, T = (np.asarray(m, np.float64) for m in (A, B, T))
        self.frame = lifting.frame
        Bd = T @ lifting_jacobian_at_hover(lifting) @ disturbance_matrix(dt)
        C = np.asarray(C, np.float64)
        # q_w held too: to first order a unit quaternion's scalar part does not move, and a linear
        # model would otherwise "hold" a vertical force by scaling the quaternion. Its own model
        # row is dropped for that constraint (projected out), which keeps the system square.
        q_w = C[QUATERNION][0] @ T.T
        H = np.vstack([physical_state_map(C)[list(TRACKED_COMPONENTS)] @ T.T, q_w])
        w = q_w / np.linalg.norm(q_w)
        keep = np.eye(len(w)) - np.outer(w, w)
        A, B, Bd = np.eye(len(w)) - keep @ (np.eye(len(w)) - A), keep @ B, keep @ Bd
        # pipeline.targets builds on this module (align_quaternions): imported here, not at the top.
        from pipeline.targets import steady_state

        # Linear in d and in the scalar part's deviation: the targets of the unit disturbances and
        # of a unit q_w deviation, once.
        nd, ny = Bd.shape[1], H.shape[0]
        y = np.zeros((nd + 1, ny))
        y[nd, ny - 1] = 1.0
        basis = steady_state(A, B, H, y, B_d=Bd, d=np.vstack([np.eye(nd), np.zeros((1, nd))]))
        miss = float(np.max(basis.residual)) / max(float(np.max(np.abs(Bd))), 1e-300)
        if not miss < 1e-6:
            raise ModelError(f"no steady-state target holds position and yaw under a constant disturbance "
                             f"(relative residual {miss:.2g} of the target system)")
        self.M_x, self.M_u = basis.z[:nd].T, basis.u[:nd].T
        self._w_x, self._w_u = basis.z[nd], basis.u[nd]
        self._q_vec = C[QUATERNION][1:] @ T.T

    def __call__(self, d: Array, ref_x: Array) -> tuple[Array, Array]:
        """Targets ``xi_s`` (K, n) and ``v_s`` (K, 4) for disturbances ``d`` (K, 12) at references ``ref_x`` (K, 13)."""
        q_ref = ref_x[:, QUATERNION]
        if self.frame != "world":
            d = rotate_disturbance(d, _yaw_rotation(_heading_twist(ref_x)), to_world=False)
            q_ref = to_frame(ref_x, ref_x)[:, QUATERNION]
        xi_s, v_s = d @ self.M_x.T, d @ self.M_u.T
        if not self.unit_quaternion:
            return xi_s, v_s
        # The tilt a disturbance asks for shortens the scalar part (a unit quaternion): one
        # correction of q_w to second order, so that the target is a steady state of a vehicle
        # whose quaternion stays unit.
        q_vec = q_ref[:, 1:] + xi_s @ self._q_vec.T
        dq_w = np.sqrt(np.maximum(1.0 - np.einsum("ki,ki->k", q_vec, q_vec), 0.0)) - np.abs(q_ref[:, 0])
        return xi_s + dq_w[:, None] * self._w_x, v_s + dq_w[:, None] * self._w_u


class KoopmanLQR:
    """Koopman-LQR tracking: ``u = u_ref - K_lifted (Xi(x) - Xi(x_ref))``, clipped.

    Offset-free with a ``target`` (:class:`DisturbanceTarget`): given the disturbance estimate
    ``d`` of its estimator (:meth:`set_disturbance`, each step before the call), the law
    regulates to the steady-state target, ``u = u_ref + v_s - K (xi - xi_s)``.

    Parameters
    ----------
    params
        Vehicle parameters (motor limits).
    lifting
        The lifting the model was identified with (``Xi``).
    gain
        (4, p) gain on the full lifted deviation, ``K T`` of the design stage.
    target
        Steady-state targets for a disturbance estimate, with ``K`` (4, n) the design-coordinate
        gain; None: no disturbance is used.
    """

    def __init__(self, params: QuadrotorParams, lifting: Lifting, gain: ArrayLike,
                 target: tuple[DisturbanceTarget, ArrayLike] | None = None) -> None:
        self.params = params
        self.lifting = lifting
        self.gain = np.asarray(gain, dtype=np.float64)
        if self.gain.shape != (INPUT_DIM, lifting.dim):
            raise ValueError(f"gain: expected shape ({INPUT_DIM}, {lifting.dim}), got {self.gain.shape}")
        self.target = None if target is None else target[0]
        self._K = None if target is None else np.asarray(target[1], np.float64)
        self._d: Array | None = None

    def reset(self, n_vehicles: int) -> None:
        """Forget the disturbance estimate."""
        self._d = None

    def set_disturbance(self, d: Array | None) -> None:
        """The disturbance estimate (K, 12) (:data:`DISTURBANCE_CHANNELS`) for the next call."""
        self._d = d

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        # A heading-frame lifting is evaluated in the frame of the current reference.
        e = self.lifting.lift(align_quaternions(x, ref.x), ref.x) - self.lifting.lift(ref.x, ref.x)
        u = ref.u - e @ self.gain.T
        if self.target is not None and self._d is not None:
            xi_s, v_s = self.target(self._d, ref.x)
            u += v_s + xi_s @ self._K.T
        return clip_thrusts(u, self.params)


class LocalLQR:
    """LQR on the hover linearisation of the true model: ``u = u_ref - K e``, clipped.

    Parameters
    ----------
    params
        Vehicle parameters.
    dt
        Control period, s (the linearisation is of one RK4 step).
    Q
        (12, 12) weight on the error state ``[dp, dv, dtheta, domega]``.
    R
        (4, 4) weight on the motor thrusts.
    """

    def __init__(self, params: QuadrotorParams, dt: float, Q: ArrayLike, R: ArrayLike) -> None:
        self.params = params
        A, B = hover_linearization(params, dt)
        self.gain = dlqr(A, B, Q, R).K

    def reset(self, n_vehicles: int) -> None:
        """Stateless: nothing to reset."""

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        # The hover linearisation at heading psi is the one at heading 0 turned by psi: express the
        # error in the frame of the reference heading, so the gain serves every heading.
        e = state_error(to_frame(x, ref.x), to_frame(ref.x, ref.x))
        return clip_thrusts(ref.u - e @ self.gain.T, self.params)


def _check_koopman(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    """``check`` of the Koopman controllers' own keys: ``offset_free`` (bool) and ``feedforward``."""
    cfg = dict(cfg)
    if not isinstance(cfg.pop("offset_free", True), bool):
        raise ConfigError("offset_free", f"must be true or false, got {cfg.get('offset_free')!r}")
    feedforward_only(cfg, params)


def disturbance_target(ctx: ControllerContext) -> DisturbanceTarget:
    """:class:`DisturbanceTarget` of the identified model and design of ``ctx``."""
    d = ctx.design
    return DisturbanceTarget(ctx.lifting, d["A_design"], d["B_design"], d["T"], ctx.model["C"], ctx.dt)


#: Why an offset-free controller was built without its disturbance target, once per reason
#: (a builder runs once per closed-loop batch; the warning line is written once).
_FALLBACKS_SAID: set[str] = set()


def offset_free_target(ctx: ControllerContext, offset_free: bool) -> tuple[DisturbanceTarget | None, str]:
    """The controller's :class:`DisturbanceTarget` (``None`` where ``offset_free`` is false) and
    why it has none although asked for (empty otherwise).

    A model with no steady state that holds position and yaw under a constant disturbance
    cannot be offset-free: the controller then regulates about the reference without the
    target (plain Koopman control), and one ``warning:`` line on stderr says so. The reason
    is kept on the controller (``offset_free_fallback``), where the report reads it.
    """
    if not offset_free:
        return None, ""
    try:
        return disturbance_target(ctx), ""
    except ModelError as exc:
        reason = f"offset_free: {exc}; regulating about the reference without a disturbance target"
        if reason not in _FALLBACKS_SAID:
            _FALLBACKS_SAID.add(reason)
            print(f"warning: {reason}", file=sys.stderr)
        return None, reason


@register("koopman_lqr", check=_check_koopman)
def _build_koopman_lqr(cfg: Mapping[str, Any], ctx: ControllerContext) -> KoopmanLQR:
    target, fallback = offset_free_target(ctx, cfg.get("offset_free", True))
    lqr = KoopmanLQR(ctx.params, ctx.lifting, ctx.design["K_lifted"],
                     None if target is None else (target, ctx.design["K"]))
    lqr.offset_free_fallback = fallback
    return model_fed(lqr, cfg, ctx)


@register("local_lqr", check=no_parameters)
def _build_local_lqr(cfg: Mapping[str, Any], ctx: ControllerContext) -> LocalLQR:
    # The design's weights, so that it differs from the Koopman-LQR only in the model.
    return LocalLQR(ctx.params, ctx.dt, ctx.design["Q_physical"], ctx.design["R"])


#: Names of the 12 error-state components, in :func:`state_error` order.
ERROR_STATE_NAMES: tuple[str, ...] = ("p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "roll", "pitch", "yaw",
                                      "omega_x", "omega_y", "omega_z")


def lifting_jacobian_at_hover(lifting: Lifting, step: float = 1e-6) -> Array:
    """``d Xi(perturb(hover, e)) / d e`` (p, 12) at ``e = 0``, by central differences.

    A heading-frame lifting is anchored at the hover reference, as the Koopman-LQR anchors it.
    """
    x0 = hover_state()
    eye = np.eye(PHYSICAL_DIM) * step
    z = lifting.lift(perturb(x0, np.concatenate([eye, -eye])), x0)
    return (z[:PHYSICAL_DIM] - z[PHYSICAL_DIM:]).T / (2 * step)


def _shares(vector: Array, names: Sequence[str], stop: float, most: int) -> str:
    """``"name share%"`` of the components holding most of ``|vector|^2``, largest first, until
    their shares reach ``stop`` or ``most`` are listed."""
    share = np.abs(vector) ** 2
    share = share / share.sum() if share.sum() > 0 else share
    acts, total = [], 0.0
    for j in np.argsort(-share, kind="stable")[:most]:
        acts.append(f"{names[j]} {share[j]:.0%}")
        total += share[j]
        if total >= stop:
            break
    return ", ".join(acts)


def describe_modes(eigenvalues: ArrayLike, vectors: ArrayLike, dt: float, n_slowest: int,
                   names: tuple[str, ...] = ERROR_STATE_NAMES, lifted: ArrayLike | None = None,
                   lifted_names: Sequence[str] = (), excluded: ArrayLike = (),
                   n_observables: int = 3) -> list[dict[str, Any]]:
    """The ``n_slowest`` modes (largest ``|lambda|``, one per conjugate pair) and what they move.

    Parameters
    ----------
    eigenvalues : (n,) array_like
        Discrete-time eigenvalues.
    vectors : (12, n) array_like
        Each mode's eigenvector in the physical error coordinates ``names``.
    dt
        Sample period, s.
    n_slowest
        How many modes to list.
    lifted : (p, n) array_like, optional
        The same eigenvectors in the lifted coordinates ``lifted_names`` (for ``observables``).
    excluded : array_like
        Eigenvalues a design left alone (uncontrollable); a mode within 1e-6 of one is flagged.
    n_observables
        Most lifted coordinates listed per mode.

    Returns
    -------
    list of dict
        ``magnitude`` |lambda|, ``time_constant_s`` ``-dt / ln|lambda|`` (inf on the unit
        circle, negative for an unstable mode: minus its e-folding time), ``frequency_rad_s``
        ``|arg lambda| / dt``, ``excluded``, ``acts_on``: the physical components holding most
        of the eigenvector (each with its share of ``|v|^2``, largest first, until 80 %), and
        ``observables``: the (at most ``n_observables``) lifted coordinates holding most of it
        (empty without ``lifted``).
    """
    lam = np.asarray(eigenvalues, dtype=np.complex128)
    V = np.asarray(vectors, dtype=np.complex128)
    W = None if lifted is None else np.asarray(lifted, dtype=np.complex128)
    skip = np.asarray(excluded, dtype=np.complex128).ravel()
    order = np.argsort(-np.abs(lam), kind="stable")
    rows: list[dict[str, Any]] = []
    for i in order:
        if len(rows) == n_slowest:
            break
        if lam[i].imag < 0:  # its conjugate stands for the pair
            continue
        mag = float(abs(lam[i]))
        rows.append({"magnitude": mag,
                     "time_constant_s": float(-dt / np.log(mag)) if 0 < mag != 1 else float("inf"),
                     "frequency_rad_s": float(abs(np.angle(lam[i])) / dt),
                     "excluded": bool(skip.size and np.min(np.abs(skip - lam[i])) < 1e-6),
                     "acts_on": _shares(V[:, i], names, 0.8, len(names)),
                     "observables": "" if W is None else _shares(W[:, i], lifted_names, 1.0, n_observables)})
    return rows


def hover_closed_loop_modes(params: QuadrotorParams, dt: float, lifting: Lifting, gain: ArrayLike,
                            n_slowest: int = 6) -> list[dict[str, Any]]:
    """Slowest modes of the TRUE vehicle at hover under the Koopman-LQR ``u = u_ref - gain dXi``.

    The closed loop the vehicle actually flies near hover: ``A_h - B_h gain J`` with
    ``(A_h, B_h)`` from :func:`hover_linearization` and ``J`` from
    :func:`lifting_jacobian_at_hover`. It differs from the model's closed loop ``A - B K``
    wherever the identified model is wrong. See :func:`describe_modes` for the rows.
    """
    A, B = hover_linearization(params, dt)
    J = lifting_jacobian_at_hover(lifting)
    lam, V = np.linalg.eig(A - B @ np.asarray(gain, np.float64) @ J)
    return describe_modes(lam, V, dt, n_slowest)
