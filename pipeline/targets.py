"""Targets from an identified model: the state and input a reference asks of the model, not of physics.

A Koopman controller tracks ``u = u_ref - K (Xi(x) - Xi(x_ref))``. The reference state ``x_ref``
follows from the flat outputs (position, yaw and their derivatives) by kinematics alone: the thrust
axis is along ``a + g e3``, the body rates come from the jerk (:func:`pipeline.trajectories.reference_from_flat_outputs`).
The reference *input* does not: ``m |a + g e3|`` and ``J omegadot + omega x J omega`` need the
vehicle's mass and inertia. Taking it from the nominal parameters hands a data-driven controller
the physics it is meant to learn, and under a mismatched vehicle (heavier, slower to turn) it is
wrong by exactly the mismatch, which the feedback then holds as a steady offset. Here the input
comes from the identified model instead:

* :func:`steady_state` -- the steady-state target calculation (Muske and Rawlings, 1993;
  Pannocchia and Rawlings, 2003): ``(z_s, u_s)`` with ``z_s = A z_s + B u_s + B_d d`` and
  ``C_y z_s = y_ref``, least squares where the equations are inconsistent, and of all the
  least-squares solutions the one closest to a prior ``(z_prior, u_prior)``. With a disturbance
  estimate ``d`` entering through ``B_d`` this is the target of offset-free control.
* :func:`hover_output` -- the outputs of a hover at a position and heading (``C_y``, ``y_ref``).
* :func:`feedforward` -- the input along a whole reference: at every step the ``u_k`` that
  takes the model from ``Xi(x_ref,k)`` as close as it can to ``Xi(x_ref,k+1)`` in a given
  weight (least squares; Gauss-Newton on the bilinear terms), the lifted state kept on the
  lifting's manifold (``z_ref = Xi(x_ref)``) rather than solved for.
* :class:`ModelFeedforward` -- wraps a controller so that the ``u_ref`` it reads (each step's
  :class:`~pipeline.trajectories.ReferenceSample` and a previewed
  :class:`~pipeline.trajectories.Reference`) is :func:`feedforward`'s.

Units: thrusts N, states as :mod:`pipeline.state`; one model step is one sample period.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.bilinear import Bilinear
from pipeline.control_design import physical_state_map
from pipeline.errors import ConfigError, DataError
from pipeline.observables import Lifting
from pipeline.state import ANGULAR_VELOCITY, POSITION, QUATERNION, VELOCITY
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

#: Where a Koopman controller's reference input comes from: the identified model
#: (:func:`feedforward`) or differential flatness with the vehicle's parameters (``Reference.u``).
FEEDFORWARD_SOURCES: tuple[str, ...] = ("model", "flatness")
#: The default: no Koopman controller reads the vehicle's parameters.
DEFAULT_FEEDFORWARD = "model"
#: Relative singular-value cut-off of the target equations' least-squares solve.
_RCOND = 1e-12
#: Gauss-Newton iterations of :func:`feedforward` on a model with bilinear or quadratic input terms.
_GAUSS_NEWTON_ITERATIONS = 4


@dataclass(frozen=True)
class SteadyState:
    """A steady-state target of a lifted model.

    Attributes
    ----------
    z : (..., p) array
        Lifted target state ``z_s``.
    u : (..., m) array
        Target input ``u_s``, N.
    residual : (...) array
        ``||[(I - A) z_s - B u_s - B_d d; C_y z_s - y_ref]||_2``: zero when the target exists
        exactly, else what least squares left over.
    """

    z: Array
    u: Array
    residual: Array


def _finite(name: str, value: ArrayLike) -> Array:
    a = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise DataError(f"{name}: contains non-finite entries")
    return a


def steady_state(A: ArrayLike, B: ArrayLike, C_y: ArrayLike, y_ref: ArrayLike, *,
                 B_d: ArrayLike | None = None, d: ArrayLike | None = None,
                 z_prior: ArrayLike | None = None, u_prior: ArrayLike | None = None) -> SteadyState:
    """Steady-state target ``(z_s, u_s)`` of ``z+ = A z + B u + B_d d`` with outputs ``C_y z_s = y_ref``.

    Solves ``[[I - A, -B], [C_y, 0]] [z_s; u_s] = [B_d d; y_ref]`` in the least-squares sense;
    where that leaves freedom (more unknowns than independent equations), the solution nearest
    ``[z_prior; u_prior]`` in the Euclidean norm. Rows of ``C_y`` are the outputs the target must
    hold: for a lifted model with a constant observable include its row (``z_c = 1``).

    Parameters
    ----------
    A : (p, p) array_like
    B : (p, m) array_like
    C_y : (n_y, p) array_like
        Output rows.
    y_ref : (..., n_y) array_like
        Output references (a batch along the leading axes).
    B_d : (p, n_d) array_like, optional
        How a disturbance enters the model (offset-free control); needs ``d``.
    d : (..., n_d) array_like, optional
        Disturbance estimate.
    z_prior : (..., p) array_like, optional
        Preferred state where the target is not unique (default zero).
    u_prior : (..., m) array_like, optional
        Preferred input, N (default zero).

    Returns
    -------
    SteadyState

    Raises
    ------
    ValueError
        Shapes that do not fit together, or ``B_d`` without ``d`` (or the reverse).
    DataError
        Non-finite inputs.
    """
    A, B, C_y = _finite("A", A), _finite("B", B), _finite("C_y", C_y)
    p, m = B.shape
    if A.shape != (p, p) or C_y.ndim != 2 or C_y.shape[1] != p:
        raise ValueError(f"shapes do not fit: A {A.shape}, B {B.shape}, C_y {C_y.shape}")
    y = _finite("y_ref", y_ref)
    if y.shape[-1] != C_y.shape[0]:
        raise ValueError(f"y_ref: last axis must have {C_y.shape[0]} entries, got shape {y.shape}")
    batch = y.shape[:-1]
    rhs_top = np.zeros(batch + (p,))
    if (B_d is None) != (d is None):
        raise ValueError("B_d and d: give both or neither")
    if B_d is not None:
        B_d, d = _finite("B_d", B_d), _finite("d", d)
        if B_d.ndim != 2 or B_d.shape[0] != p or d.shape[-1] != B_d.shape[1]:
            raise ValueError(f"shapes do not fit: B_d {B_d.shape}, d {d.shape}, p = {p}")
        rhs_top = rhs_top + d @ B_d.T
    M = np.block([[np.eye(p) - A, -B], [C_y, np.zeros((C_y.shape[0], m))]])
    rhs = np.concatenate([rhs_top, np.broadcast_to(y, batch + y.shape[-1:])], axis=-1)
    prior = np.concatenate([np.broadcast_to(np.zeros(p) if z_prior is None else _finite("z_prior", z_prior), batch + (p,)),
                            np.broadcast_to(np.zeros(m) if u_prior is None else _finite("u_prior", u_prior), batch + (m,))],
                           axis=-1)
    # The minimum-norm least-squares step from the prior: of all least-squares solutions, the nearest to it.
    M_pinv = np.linalg.pinv(M, rcond=_RCOND)
    w = prior + (rhs - prior @ M.T) @ M_pinv.T
    residual = np.linalg.norm(w @ M.T - rhs, axis=-1)
    return SteadyState(w[..., :p], w[..., p:], residual)


def hover_output(C: ArrayLike, position: ArrayLike, yaw: ArrayLike,
                 constant_column: int | None = None) -> tuple[Array, Array]:
    """Outputs ``(C_y (n_y, p), y_ref (..., n_y))`` of a level hover at ``position`` (..., 3) m and ``yaw`` (...) rad.

    The rows fix position, velocity (zero), the quaternion (level, heading ``yaw``, scalar
    part positive) and the body rates (zero), and the constant observable at 1 when the lifting
    has one: the 13 state rows of ``C`` (``x = C z``) plus that one.
    """
    C = _finite("C", C)
    pos = _finite("position", position)
    psi = _finite("yaw", yaw)
    batch = np.broadcast_shapes(pos.shape[:-1], psi.shape)
    x = np.zeros(batch + (C.shape[0],))
    x[..., POSITION] = np.broadcast_to(pos, batch + (3,))
    x[..., QUATERNION.start] = np.cos(0.5 * psi)
    x[..., QUATERNION.start + 3] = np.sin(0.5 * psi)
    x[..., VELOCITY] = 0.0
    x[..., ANGULAR_VELOCITY] = 0.0
    if constant_column is None:
        return C, x
    row = np.zeros((1, C.shape[1]))
    row[0, int(constant_column)] = 1.0
    return np.vstack([C, row]), np.concatenate([x, np.ones(batch + (1,))], axis=-1)


def physical_weight(C: ArrayLike, Q_phys: ArrayLike) -> Array:
    """``G^T Q_phys G`` (p, p): the one-step residual weighted as the physical error it carries.

    Why not the LQR's cost-to-go ``T^T P T``: that also weights the observables that are not the
    state (``sin p``, ``R hat(omega)``, ...), where an identified model is wrong at the reference
    in ways the inputs should not chase: on the paper's observables in the heading frame it
    moved the hover thrust 4 % off (1.0435 m g / 4), this weight 0.01 %.
    """
    G = physical_state_map(C)
    return G.T @ np.asarray(Q_phys, np.float64) @ G


def model_hover_input(A: ArrayLike, B: ArrayLike, C: ArrayLike, constant_column: int | None) -> Array:
    """The model's hover input (m,), N: :func:`steady_state` of a hover at the origin, heading 0."""
    return steady_state(A, B, *hover_output(C, np.zeros(3), 0.0, constant_column)).u


def _input_jacobian(B: Array, bilinear: Bilinear, z: Array, u: Array) -> tuple[Array, Array]:
    """One-step map's input part at ``(z, u)``: its value ``B u + N(z, u)`` (K, p) and ``d/du`` (K, p, m)."""
    value = u @ B.T
    jac = np.broadcast_to(B, z.shape[:1] + B.shape).copy()
    if bilinear.n_columns:
        value = value + bilinear.term(z, u)
        jac += bilinear.input_jacobian(z, u)
    return value, jac


def feedforward(A: ArrayLike, B: ArrayLike, lifting: Lifting, x_ref: ArrayLike, weight: ArrayLike,
                u_start: ArrayLike, *, bilinear: Bilinear | None = None,
                B_d: ArrayLike | None = None, d: ArrayLike | None = None) -> Array:
    """Reference inputs (K, N+1, m) from the model: at every step the input that follows ``x_ref`` best.

    ``u_k = argmin_u || Xi(x_ref,k+1) - A Xi(x_ref,k) - B u - N(Xi(x_ref,k), u) - B_d d ||_W^2``,
    both liftings in the frame of ``x_ref,k`` (where the controller evaluates them), ``W`` =
    ``weight``. With bilinear or quadratic input terms the minimiser is found by Gauss-Newton
    from ``u_start``. The last step has no successor and repeats the input before it. For a
    reference that the model can follow exactly (an equilibrium of the model, a trajectory of
    it) the residual is zero and ``u_k`` is the model's input on it; for a hover it is the
    model's hover input, whatever the vehicle's nominal mass.

    Parameters
    ----------
    A : (p, p) array_like
    B : (p, m) array_like
    lifting
        The model's lifting ``Xi``.
    x_ref : (K, N+1, 13) array_like
        Reference states (from the flat outputs).
    weight : (p, p) array_like
        Symmetric PSD weight on the one-step residual (e.g. ``T^T P T`` of the LQR design: the
        cost-to-go the residual adds).
    u_start : (m,) array_like
        Where Gauss-Newton starts (and the point the bilinear terms are taken about does not
        matter): e.g. the model's own hover input from :func:`steady_state`.
    bilinear
        Bilinear input terms of the model (default none).
    B_d, d : array_like, optional
        Disturbance input matrix (p, n_d) and estimate (n_d,) or (K, n_d).

    Returns
    -------
    (K, N+1, m) array
        Reference inputs, N (unclipped).
    """
    from pipeline.lqr_control import align_quaternions  # lqr_control imports this module

    A, B, W = _finite("A", A), _finite("B", B), _finite("weight", weight)
    x_ref = _finite("x_ref", x_ref)
    K, n1 = x_ref.shape[:2]
    p, m = B.shape
    bilinear = Bilinear.none(m) if bilinear is None else bilinear
    if n1 < 1:
        raise ValueError(f"x_ref: needs at least 1 sample along axis 1, got shape {x_ref.shape}")
    if n1 == 1:
        # One sample is a reference held where it is (the controllers hold the last sample past
        # the end): its one step goes from the sample to itself.
        return feedforward(A, B, lifting, np.repeat(x_ref, 2, axis=1), weight, u_start, bilinear=bilinear,
                           B_d=B_d, d=d)[:, :1]
    now = x_ref[:, :-1].reshape(-1, x_ref.shape[-1])
    nxt = align_quaternions(x_ref[:, 1:].reshape(-1, x_ref.shape[-1]), now)
    z_now, z_next = lifting.lift(now, now), lifting.lift(nxt, now)
    target = z_next - z_now @ A.T
    if B_d is not None:
        dist = np.broadcast_to(np.asarray(d, np.float64).reshape(-1, 1, np.shape(B_d)[1]) if np.ndim(d) == 2
                               else np.asarray(d, np.float64), (K, n1 - 1, np.shape(B_d)[1])).reshape(-1, np.shape(B_d)[1])
        target = target - dist @ _finite("B_d", B_d).T
    u = np.broadcast_to(_finite("u_start", u_start), (z_now.shape[0], m)).copy()
    if not bilinear.n_columns:
        # Linear in u: one minimum-norm least-squares step, the same normal matrix for every sample.
        BW = B.T @ W
        return _hold_last_input((u + (target - u @ B.T) @ (np.linalg.pinv(BW @ B, rcond=_RCOND, hermitian=True) @ BW).T)
                                .reshape(K, n1 - 1, m))
    for _ in range(_GAUSS_NEWTON_ITERATIONS):
        value, jac = _input_jacobian(B, bilinear, z_now, u)
        r = target - value
        jw = np.einsum("kpm,pq->kmq", jac, W)
        # Minimum-norm Gauss-Newton step: inputs the weighted residual cannot see stay where they are.
        u = u + np.einsum("kij,kj->ki", np.linalg.pinv(jw @ jac, rcond=_RCOND, hermitian=True),
                          np.einsum("kmq,kq->km", jw, r))
    return _hold_last_input(u.reshape(K, n1 - 1, m))


def _hold_last_input(u: Array) -> Array:
    """``u`` (K, N, m) with its last input repeated once more along axis 1 (the step without a successor)."""
    return np.concatenate([u, u[:, -1:]], axis=1)


class ModelFeedforward:
    """A controller whose reference input is the model's (:func:`feedforward`), not the flatness one.

    Follows :class:`~pipeline.controllers.Controller` plus ``preview``: the reference input of
    the whole flight is computed once in :meth:`preview` (which
    :func:`pipeline.controllers.start_flight` calls) and the wrapped controller then sees it in
    place of ``Reference.u`` and ``ReferenceSample.u``; it keeps counting its calls to know where
    on the reference it is (past the end the last input is held). Everything else is the wrapped
    controller's (attribute access falls through to it, e.g. an MPC's ``stats``).

    Parameters
    ----------
    controller
        The controller to feed.
    A, B, lifting, weight, u_start, bilinear
        As :func:`feedforward`.
    """

    def __init__(self, controller: Any, A: ArrayLike, B: ArrayLike, lifting: Lifting, weight: ArrayLike,
                 u_start: ArrayLike, bilinear: Bilinear | None = None) -> None:
        self.controller = controller
        self._model = (np.asarray(A, np.float64), np.asarray(B, np.float64), lifting,
                       np.asarray(weight, np.float64), np.asarray(u_start, np.float64), bilinear)
        self._u: Array | None = None
        self._k = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["controller"], name)

    def reset(self, n_vehicles: int) -> None:
        """Reset the wrapped controller; :meth:`preview` must follow before the first call."""
        self.controller.reset(n_vehicles)
        self._u, self._k = None, 0

    def preview(self, reference: Reference) -> None:
        """The model's reference inputs for ``reference``, passed on to a previewing controller."""
        A, B, lifting, W, u0, bilinear = self._model
        self._u = feedforward(A, B, lifting, reference.x, W, u0, bilinear=bilinear)
        inner = getattr(self.controller, "preview", None)
        if inner is not None:
            inner(replace(reference, u=self._u))

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        if self._u is None:
            raise RuntimeError("ModelFeedforward: preview(reference) must be called after reset")
        u = self._u[:, min(self._k, self._u.shape[1] - 1)]
        self._k += 1
        return self.controller(x, ref._replace(u=u))


def with_feedforward(controller: Any, source: str, A: ArrayLike, B: ArrayLike, C: ArrayLike, lifting: Lifting,
                     weight: ArrayLike, bilinear: Bilinear | None = None) -> Any:
    """``controller`` fed by the model (:class:`ModelFeedforward`, Gauss-Newton from the model's
    hover input) for ``source == "model"``; unchanged for ``"flatness"``.

    Raises
    ------
    ConfigError
        Key ``feedforward`` for an unknown source.
    """
    check_source(source)
    if source == "flatness":
        return controller
    u_start = model_hover_input(A, B, C, lifting.constant_column)
    return ModelFeedforward(controller, A, B, lifting, weight, u_start, bilinear)


def check_source(source: Any) -> None:
    """Raise ConfigError (key ``feedforward``) unless ``source`` is one of :data:`FEEDFORWARD_SOURCES`."""
    if source not in FEEDFORWARD_SOURCES:
        raise ConfigError("feedforward", f"unknown value {source!r}; valid: " + ", ".join(FEEDFORWARD_SOURCES))


def feedforward_only(cfg: Mapping[str, Any], params: Any = None) -> None:
    """``check`` of a controller type whose one parameter is ``feedforward`` (a :data:`FEEDFORWARD_SOURCES` value)."""
    unknown = sorted(set(cfg) - {"feedforward"})
    if unknown:
        raise ConfigError(unknown[0], "unknown parameter (this controller type takes only 'feedforward')")
    check_source(cfg.get("feedforward", DEFAULT_FEEDFORWARD))


def model_fed(controller: Any, cfg: Mapping[str, Any], ctx: Any) -> Any:
    """A Koopman controller of the design in ``ctx`` (a
    :class:`~pipeline.controller_registry.ControllerContext`) with its ``feedforward`` option
    applied: fed by the control model (``A``, ``B``, ``C``, lifting), the residual weighted by
    :func:`physical_weight` with the design's ``Q_physical``."""
    design, model = ctx.design, ctx.model
    weight = physical_weight(model["C"], design["Q_physical"])
    return with_feedforward(controller, cfg.get("feedforward", DEFAULT_FEEDFORWARD), model["A"], model["B"],
                            model["C"], ctx.lifting, weight)
