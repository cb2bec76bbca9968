"""LQR controllers that fly the nonlinear simulator: Koopman-LQR and the local (hover) LQR.

Both follow :class:`~pipeline.controllers.Controller` and track a full-state reference with its
feedforward thrusts: ``u = u_ref - K (error)``, clipped to the motor limits.

- :class:`KoopmanLQR` acts on the lifted deviation ``Xi(x) - Xi(x_ref)`` with the gain designed
  on the identified lifted model (paper, section "LQR Meets Koopman Linearization").
- :class:`LocalLQR` acts on the 12-dimensional error state with the gain designed on the
  Jacobian of the true RK4 map at hover: the local linearisation the paper argues against.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.control_design import PHYSICAL_DIM, dlqr
from pipeline.controller_registry import ControllerContext, no_parameters, register
from pipeline.controllers import clip_thrusts
from pipeline.dynamics import QuadrotorParams, hover_state, rk4_step
from pipeline.observables import Lifting, to_frame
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


def hover_linearization(params: QuadrotorParams, dt: float, step: float = 1e-6) -> tuple[Array, Array]:
    """Discrete Jacobians ``(A (12, 12), B (12, 4))`` of the RK4 map at hover, in error coordinates.

    Central differences of :func:`pipeline.dynamics.rk4_step` (the map the simulator applies)
    about ``x = hover, u = m g / 4``; ``step`` is the perturbation of each coordinate.
    """
    x0 = hover_state()
    u0 = np.full(INPUT_DIM, params.hover_thrust)
    eye = np.eye(PHYSICAL_DIM) * step
    ref = np.repeat(x0[None], 2 * PHYSICAL_DIM, axis=0)
    x_pm = perturb(x0, np.concatenate([eye, -eye]))
    nxt = rk4_step(x_pm, np.repeat(u0[None], 2 * PHYSICAL_DIM, axis=0), params, dt)
    err = state_error(nxt, ref)
    A = (err[:PHYSICAL_DIM] - err[PHYSICAL_DIM:]).T / (2 * step)
    du = np.eye(INPUT_DIM) * step
    u_pm = np.concatenate([u0 + du, u0 - du])
    nxt_u = rk4_step(np.repeat(x0[None], 2 * INPUT_DIM, axis=0), u_pm, params, dt)
    err_u = state_error(nxt_u, ref[: 2 * INPUT_DIM])
    B = (err_u[:INPUT_DIM] - err_u[INPUT_DIM:]).T / (2 * step)
    return A, B


class KoopmanLQR:
    """Koopman-LQR tracking: ``u = u_ref - K_lifted (Xi(x) - Xi(x_ref))``, clipped.

    Parameters
    ----------
    params
        Vehicle parameters (motor limits).
    lifting
        The lifting the model was identified with (``Xi``).
    gain
        (4, p) gain on the full lifted deviation, ``K T`` of the design stage.
    """

    def __init__(self, params: QuadrotorParams, lifting: Lifting, gain: ArrayLike) -> None:
        self.params = params
        self.lifting = lifting
        self.gain = np.asarray(gain, dtype=np.float64)
        if self.gain.shape != (INPUT_DIM, lifting.dim):
            raise ValueError(f"gain: expected shape ({INPUT_DIM}, {lifting.dim}), got {self.gain.shape}")

    def reset(self, n_vehicles: int) -> None:
        """Stateless: nothing to reset."""

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        # A heading-frame lifting is evaluated in the frame of the current reference.
        e = self.lifting.lift(align_quaternions(x, ref.x), ref.x) - self.lifting.lift(ref.x, ref.x)
        return clip_thrusts(ref.u - e @ self.gain.T, self.params)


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


@register("koopman_lqr", check=feedforward_only)
def _build_koopman_lqr(cfg: Mapping[str, Any], ctx: ControllerContext) -> KoopmanLQR:
    return model_fed(KoopmanLQR(ctx.params, ctx.lifting, ctx.design["K_lifted"]), cfg, ctx)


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
