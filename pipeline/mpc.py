"""Koopman MPC (Korda and Mezic, 2018): a condensed QP on the lifted linear model.

The lifted model in design coordinates (:mod:`pipeline.control_design`), ``xi = T (z - z_ref)``
and ``v = u - u_ref``, reads

    xi_{k+1} = A xi_k + B v_k + d_k,    d_k = T (A_z z_ref_k + B_z u_ref_k - z_ref_{k+1}),

where ``d_k`` is what the identified model gets wrong about the reference itself (zero at an
equilibrium of the model; ``model_residual=False`` drops it, which is the LQR's assumption).
Over a horizon of ``N`` steps the MPC minimises

    sum_{k=1}^{N-1} xi_k^T Q xi_k + xi_N^T P xi_N + sum_{k=0}^{N-1} v_k^T R v_k

subject to the motor limits ``u_min - u_ref_k <= v_k <= u_max - u_ref_k``, with the whole
flatness reference previewed. Eliminating the states (the *condensed* form) leaves the ``N m``
inputs as the only variables:

    xi = Phi xi_0 + Gamma V + Gamma_d D,
    min_V 1/2 V^T H V + g^T V,   H = 2 (Gamma^T Qbar Gamma + Rbar),
    g = 2 Gamma^T Qbar (Phi xi_0 + Gamma_d D) = F0 xi_0 + Fd D,

so ``H`` (N m, N m), ``F0`` and ``Fd`` are computed once and the per-step work is two small
matrix-vector products plus a box-constrained QP whose size does not depend on the lift
dimension.

Move blocking (``block_from``, ``block_steps``): the moves after the first ``block_from`` are
each held for ``block_steps`` steps, so ``M`` decision moves (``horizon``) look
``block_from + (M - block_from) block_steps`` steps ahead. ``V = E W`` with the 0/1 expansion
``E``; the QP in ``W`` is the one above projected by ``E`` and stays ``M m`` wide. A held move
must respect the limits at every step it is held (the tightest bounds of its block). The
prediction then reaches past the time the vehicle needs to stop a spin-up that the motor
limits make slow (yaw: ``c_tau`` times a difference of thrusts); a short unblocked horizon with
the unconstrained DARE tail as terminal cost misses that and lost 3 of 80 held-out flights. With ``P`` the DARE solution and the limits inactive, the first move is exactly the
LQR's (dynamic programming), which the tests check.

Each step: the unconstrained minimiser ``-H^-1 g`` (one product with ``H^-1``, factored once) is taken when it already
respects the limits (``shortcut``); otherwise OSQP solves the QP, warm-started from the previous
step's shifted solution. When OSQP does not report ``solved``, the controller falls back to the
rest of its previous plan (shifted by one step, clipped to the limits), or, without one, to the
clipped LQR ``u_ref - K xi_0``; :class:`MpcStats` counts every case. Solve times are kept in
memory only (``solve_times``): they are wall-clock and must not reach an artifact.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from pipeline.controller_registry import ControllerContext, register
from pipeline.controllers import clip_thrusts
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.lqr_control import DisturbanceTarget, align_quaternions, offset_free_target
from pipeline.observables import Lifting
from pipeline.state import INPUT_DIM
from pipeline.targets import feedforward_only, model_fed
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

TERMINAL_COSTS: tuple[str, ...] = ("dare", "stage")
#: Bound violation (N) up to which the unconstrained minimiser counts as feasible.
_FEASIBILITY_TOL = 1e-12


@dataclass(frozen=True)
class MpcSettings:
    """Parameters of :class:`KoopmanMPC` (config group ``controller``, ``type: koopman_mpc``).

    Attributes
    ----------
    horizon
        Decision moves ``M`` (the QP has ``4 M`` variables); without blocking the prediction
        horizon in steps.
    block_from
        Moves ``0 .. block_from - 1`` last one step each; the later ones ``block_steps`` each.
    block_steps
        Steps each move from ``block_from`` on is held (1: no blocking).
    terminal
        ``"dare"``: terminal weight = the DARE solution of the design (infinite-horizon tail);
        ``"stage"``: the stage weight ``Q``.
    model_residual
        Include the model's residual on the reference ``d_k`` in the prediction.
    shortcut
        Take the unconstrained minimiser when it respects the limits (exact, no iterations).
    eps_abs, eps_rel
        OSQP absolute / relative tolerances.
    max_iter
        OSQP iteration limit; a solve that hits it takes the fallback.
    polishing
        OSQP solution polishing (active-set refinement to high accuracy).
    adaptive_rho_interval
        Iterations between OSQP's step-size updates. Fixed, not 0: OSQP's automatic interval
        depends on the measured setup time, which would make reruns differ.
    """

    horizon: int = 20
    block_from: int = 0
    block_steps: int = 1
    terminal: str = "dare"
    model_residual: bool = False
    shortcut: bool = True
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 4000
    polishing: bool = False
    adaptive_rho_interval: int = 25

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an out-of-range value."""
        for key in ("horizon", "block_steps", "max_iter", "adaptive_rho_interval"):
            value = getattr(self, key)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ConfigError(key, f"must be an integer >= 1, got {value!r}")
        for key in ("eps_abs", "eps_rel"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(key, f"must be > 0, got {value}")
        if isinstance(self.block_from, bool) or int(self.block_from) != self.block_from or self.block_from < 0:
            raise ConfigError("block_from", f"must be an integer >= 0, got {self.block_from!r}")
        if self.terminal not in TERMINAL_COSTS:
            raise ConfigError("terminal", f"unknown value {self.terminal!r}; valid: "
                              + ", ".join(TERMINAL_COSTS))

    def hold(self) -> tuple[int, ...]:
        """Steps each of the ``horizon`` moves is held."""
        M, first = int(self.horizon), min(int(self.block_from), int(self.horizon))
        return (1,) * first + (int(self.block_steps),) * (M - first)

    def osqp_settings(self) -> dict[str, Any]:
        """Keyword arguments of ``osqp.OSQP.setup``."""
        return {"eps_abs": float(self.eps_abs), "eps_rel": float(self.eps_rel),
                "max_iter": int(self.max_iter), "polishing": bool(self.polishing),
                "adaptive_rho_interval": int(self.adaptive_rho_interval),
                "warm_starting": True, "verbose": False}


def _hold_last(a: Array, n: int) -> Array:
    """``a`` (K, L, ...) with its last sample repeated ``n`` more times along axis 1."""
    return np.concatenate([a, np.repeat(a[:, -1:], n, axis=1)], axis=1)


class CondensedQP:
    """The condensed MPC QP of a linear model ``xi+ = A xi + B v + d``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n, n) array_like
        Stage weight on ``xi_1 .. xi_{N-1}``.
    R : (m, m) array_like
        Input weight, positive definite.
    P : (n, n) array_like
        Terminal weight on ``xi_N``.
    horizon
        ``N`` >= 1 steps.
    hold
        Optional move blocking: steps each decision move is held (positive, summing to ``N``);
        default one move per step.

    Attributes
    ----------
    H : (M m, M m) array
        Hessian of ``1/2 W^T H W + g^T W`` over the ``M`` moves ``W`` (``V = E W``).
    F0 : (M m, n) array
    Fd : (M m, N n) array
        ``g = F0 xi_0 + Fd D`` with ``D = [d_0; ...; d_{N-1}]``.
    E : (N m, M m) array
        The move expansion ``V = E W`` (the identity without blocking).
    """

    def __init__(self, A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, P: ArrayLike,
                 horizon: int, hold: tuple[int, ...] | None = None) -> None:
        A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
        n, m = B.shape
        if A.shape != (n, n):
            raise ValueError(f"A: expected shape ({n}, {n}), got {A.shape}")
        N = int(horizon)
        if N < 1:
            raise ValueError(f"horizon: must be >= 1, got {horizon}")
        hold = (1,) * N if hold is None else tuple(int(h) for h in hold)
        if min(hold) < 1 or sum(hold) != N:
            raise ValueError(f"hold: must be positive steps summing to horizon {N}, got {hold}")
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(A @ powers[-1])
        phi = np.vstack(powers[1:])
        # Row block k (xi_{k+1}), column block j: A^(k-j) applied to input / residual j <= k.
        gamma_d = np.zeros((N * n, N * n))
        for k in range(N):
            for j in range(k + 1):
                gamma_d[k * n:(k + 1) * n, j * n:(j + 1) * n] = powers[k - j]
        gamma = gamma_d @ np.kron(np.eye(N), B)
        qbar = scipy.linalg.block_diag(*([np.asarray(Q, np.float64)] * (N - 1)
                                         + [np.asarray(P, np.float64)]))
        rbar = np.kron(np.eye(N), np.asarray(R, np.float64))
        gq = gamma.T @ qbar
        H = 2.0 * (gq @ gamma + rbar)
        F0, Fd = 2.0 * gq @ phi, 2.0 * gq @ gamma_d
        self.E = np.kron(np.repeat(np.eye(len(hold)), hold, axis=0), np.eye(m))
        if len(hold) < N:
            H, F0, Fd = self.E.T @ H @ self.E, self.E.T @ F0, self.E.T @ Fd
        self.H = 0.5 * (H + H.T)
        self.F0, self.Fd = F0, Fd
        self.n, self.m, self.horizon, self.hold = n, m, N, hold
        #: First step of each move (for the moves' bounds).
        self.move_starts = np.concatenate([[0], np.cumsum(hold)[:-1]]).astype(np.intp)
        # The inverse once (by Cholesky): each step's unconstrained minimisers are then one
        # matrix product for the whole batch, where a triangular solve per step cost ~40x more.
        self._neg_inverse = -scipy.linalg.cho_solve(scipy.linalg.cho_factor(self.H), np.eye(self.H.shape[0]))
        self._neg_inverse = 0.5 * (self._neg_inverse + self._neg_inverse.T)

    def gradient(self, xi0: Array, D: Array) -> Array:
        """``g`` (K, M m) for initial states ``xi0`` (K, n) and residuals ``D`` (K, N n)."""
        return xi0 @ self.F0.T + D @ self.Fd.T

    def unconstrained(self, g: Array) -> Array:
        """Minimisers ``-H^-1 g`` (K, M m) of the QP without limits."""
        return g @ self._neg_inverse

    def osqp_problem(self) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """``(P, A)`` for OSQP: the upper triangle of ``H`` and the identity (box limits)."""
        return sp.csc_matrix(np.triu(self.H)), sp.identity(self.H.shape[0], format="csc")

    def move_bounds(self, lo: Array, hi: Array) -> tuple[Array, Array]:
        """Bounds (K, M m) on the moves from per-step bounds (K, N, m): the tightest over each block."""
        K = lo.shape[0]
        if len(self.hold) == self.horizon:
            return lo.reshape(K, -1), hi.reshape(K, -1)
        return (np.maximum.reduceat(lo, self.move_starts, axis=1).reshape(K, -1),
                np.minimum.reduceat(hi, self.move_starts, axis=1).reshape(K, -1))

    def expand(self, plan: Array) -> Array:
        """Per-step inputs (K, N, m) of move plans (K, M m)."""
        K = plan.shape[0]
        return np.repeat(plan.reshape(K, len(self.hold), self.m), self.hold, axis=1)


@dataclass
class MpcStats:
    """Counts of what each MPC step did (deterministic: no times here).

    ``steps`` counts vehicle-steps; each is ``unconstrained`` (the shortcut was feasible) or a
    QP solve with an OSQP ``status``; a solve whose status is not ``solved`` took the
    fallback ``fallback_plan`` (shifted previous plan) or ``fallback_lqr``.
    """

    steps: int = 0
    unconstrained: int = 0
    qp_solves: int = 0
    fallback_plan: int = 0
    fallback_lqr: int = 0
    status: Counter = field(default_factory=Counter)
    #: Largest amount (N) by which a solved QP's plan left the motor limits before clipping.
    max_bound_violation: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        return {"steps": self.steps, "unconstrained": self.unconstrained,
                "qp_solves": self.qp_solves, "fallback_plan": self.fallback_plan,
                "fallback_lqr": self.fallback_lqr,
                "status": {k: int(v) for k, v in sorted(self.status.items())},
                "max_bound_violation": self.max_bound_violation}


class KoopmanMPC:
    """Koopman MPC tracking a previewed flatness reference under motor limits.

    Follows :class:`~pipeline.controllers.Controller` plus ``preview(reference)``, which
    :func:`pipeline.simulation.simulate` calls before the flight: the controller then knows the
    whole reference and counts its calls to know where on it it is. Past the reference's end
    the last sample is held.

    Parameters
    ----------
    params
        Vehicle parameters (motor limits).
    lifting
        The model's lifting ``Xi``.
    A_z, B_z : (p, p), (p, 4) array_like
        Identified lifted model (for the residual on the reference).
    T : (n, p) array_like
        Design coordinates ``xi = T (z - z_ref)``.
    A, B : (n, n), (n, 4) array_like
        Design model.
    Q, R, P : array_like
        Design weights and DARE solution.
    K : (4, n) array_like
        LQR gain of the design (the fallback of last resort).
    settings
        :class:`MpcSettings`.
    target
        Steady-state targets for a disturbance estimate (offset-free, :meth:`set_disturbance`):
        the plan regulates ``xi - xi_s`` and ``v - v_s``, and the motor limits bound
        ``u_ref + v_s + v``, so the thrust the disturbance takes is no longer available to the plan.
    """

    def __init__(self, params: QuadrotorParams, lifting: Lifting, A_z: ArrayLike, B_z: ArrayLike,
                 T: ArrayLike, A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 P: ArrayLike, K: ArrayLike, settings: MpcSettings,
                 target: DisturbanceTarget | None = None) -> None:
        settings.validate()
        self.target = target
        self._dist: Array | None = None
        self.params, self.lifting, self.settings = params, lifting, settings
        self.A_z, self.B_z = np.asarray(A_z, np.float64), np.asarray(B_z, np.float64)
        self.T, self.K = np.asarray(T, np.float64), np.asarray(K, np.float64)
        if settings.model_residual and lifting.frame != "world":
            # The residual along the horizon would have to be lifted in the frame of each step's
            # reference, a different frame for every prediction.
            raise ConfigError("model_residual", f"needs a world-frame lifting, the model's is {lifting.frame!r}")
        terminal = P if settings.terminal == "dare" else Q
        hold = settings.hold()
        self.qp = CondensedQP(A, B, Q, R, terminal, sum(hold), hold)
        self._P_osqp, self._A_osqp = self.qp.osqp_problem()
        self.stats = MpcStats()
        #: Wall-clock seconds of each OSQP solve (in memory only, never in an artifact).
        self.solve_times: list[float] = []
        self.reset(0)

    def reset(self, n_vehicles: int) -> None:
        """Forget the plans and solvers; :meth:`preview` must follow before the first call."""
        self._n = n_vehicles
        self._ref = None
        self._solvers: list[osqp.OSQP | None] = [None] * n_vehicles
        self._plan = np.zeros((n_vehicles, len(self.qp.hold) * INPUT_DIM))
        self._plan_u: Array = np.zeros((n_vehicles, self.qp.horizon, INPUT_DIM))
        self._plan_age = np.full(n_vehicles, self.qp.horizon)  # no plan yet
        self._frozen = np.zeros(n_vehicles, dtype=bool)
        self._k = 0

    def set_disturbance(self, d: Array | None) -> None:
        """The disturbance estimate (K, 12) (:data:`~pipeline.lqr_control.DISTURBANCE_CHANNELS`) for the next call."""
        self._dist = d

    def freeze(self, frozen: NDArray[np.bool_]) -> None:
        """Stop planning for the flights ``frozen`` (K,) (diverged,
        :func:`pipeline.simulation.simulate_each`): no solves, no counts."""
        self._frozen = np.asarray(frozen, dtype=bool).copy()

    def preview(self, reference: Reference) -> None:
        """Bind the reference the next flight follows (its lifted residuals, padded by the horizon)."""
        if reference.n_flights != self._n:
            raise ValueError(f"KoopmanMPC was reset for {self._n} vehicles, got {reference.n_flights}")
        N = self.qp.horizon
        self._u_ref = _hold_last(reference.u, N)
        self._d = None
        if self.settings.model_residual:
            x_ref = _hold_last(reference.x, N)
            K, L = x_ref.shape[:2]
            z = self.lifting(x_ref.reshape(K * L, -1)).reshape(K, L, -1)
            r = z[:, :-1] @ self.A_z.T + self._u_ref[:, :-1] @ self.B_z.T - z[:, 1:]
            self._d = r @ self.T.T
        self._ref = reference

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        """Motor thrusts (K, 4), N, within the limits: the first move of each vehicle's plan."""
        if self._ref is None:
            raise RuntimeError("KoopmanMPC: preview(reference) must be called after reset")
        N, m, k = self.qp.horizon, INPUT_DIM, self._k
        p = self.params
        # A heading-frame lifting is evaluated in the frame of the current reference (as the LQR).
        xi0 = (self.lifting.lift(align_quaternions(x, ref.x), ref.x) - self.lifting.lift(ref.x, ref.x)) @ self.T.T
        u_ref = self._u_ref[:, k:k + N]
        if self.target is not None and self._dist is not None:
            # Offset-free: regulate to the disturbance's steady-state target; in the shifted
            # coordinates the model and the QP are the same, the limits move by v_s.
            xi_s, v_s = self.target(self._dist, ref.x)
            xi0 = xi0 - xi_s
            u_ref = u_ref + v_s[:, None]
        g = (xi0 @ self.qp.F0.T if self._d is None
             else self.qp.gradient(xi0, self._d[:, k:k + N].reshape(self._n, -1)))
        lo, hi = self.qp.move_bounds(p.motor_thrust_min - u_ref, p.thrust_max - u_ref)
        plan = self.qp.unconstrained(g)
        ok = np.zeros(self._n, dtype=bool)
        if self.settings.shortcut:
            ok = np.all((plan >= lo - _FEASIBILITY_TOL) & (plan <= hi + _FEASIBILITY_TOL), axis=1)
        active = ~self._frozen
        self.stats.steps += int(active.sum())
        self.stats.unconstrained += int((ok & active).sum())
        fallback = np.zeros(self._n, dtype=bool)
        for i in np.flatnonzero(~ok & active):
            solved = self._solve(i, g[i], lo[i], hi[i])
            if solved is None:
                fallback[i] = True
            else:
                plan[i] = solved
        u_plan = u_ref + self.qp.expand(plan)
        u = u_plan[:, 0].copy()
        for i in np.flatnonzero(fallback):
            age = self._plan_age[i] + 1
            if age < N:
                u[i] = self._plan_u[i, age]
                self.stats.fallback_plan += 1
            else:
                u[i] = u_ref[i, 0] - self.K @ xi0[i]
                self.stats.fallback_lqr += 1
        keep = ~fallback
        self._plan[keep] = plan[keep]
        self._plan_u[keep] = u_plan[keep]
        self._plan_age[keep] = 0
        self._plan_age[fallback] += 1
        self._k += 1
        return clip_thrusts(u, p)

    def _solve(self, i: int, g: Array, lo: Array, hi: Array) -> Array | None:
        """OSQP solution of vehicle ``i``'s QP, or None when OSQP does not report solved."""
        solver = self._solvers[i]
        if solver is None:
            solver = osqp.OSQP()
            solver.setup(self._P_osqp, g, self._A_osqp, lo, hi, **self.settings.osqp_settings())
            self._solvers[i] = solver
        else:
            solver.update(q=g, l=lo, u=hi)
        m = INPUT_DIM
        # Warm start: the previous plan shifted by one move, its last move repeated (exactly the
        # plan one step on where the first move lasts one step).
        prev = self._plan[i]
        solver.warm_start(x=np.concatenate([prev[m:], prev[-m:]]))
        start = time.perf_counter()
        res = solver.solve(raise_error=False)
        self.solve_times.append(time.perf_counter() - start)
        self.stats.qp_solves += 1
        status = str(res.info.status)
        self.stats.status[status] += 1
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            return None
        x = np.asarray(res.x, dtype=np.float64)
        violation = float(max(np.max(lo - x), np.max(x - hi), 0.0))
        self.stats.max_bound_violation = max(self.stats.max_bound_violation, violation)
        return np.clip(x, lo, hi)


def _check_mpc(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    cfg = dict(cfg)
    if not isinstance(cfg.pop("offset_free", True), bool):
        raise ConfigError("offset_free", "must be true or false")
    feedforward_only({k: v for k, v in cfg.items() if k == "feedforward"}, params)
    MpcSettings(**{k: v for k, v in cfg.items() if k != "feedforward"}).validate()


@register("koopman_mpc", check=_check_mpc)
def _build_mpc(cfg: Mapping[str, Any], ctx: ControllerContext) -> KoopmanMPC:
    d, cfg = ctx.design, dict(cfg)
    target, fallback = offset_free_target(ctx, cfg.pop("offset_free", True))
    mpc = KoopmanMPC(ctx.params, ctx.lifting, ctx.model["A"], ctx.model["B"], d["T"], d["A_design"],
                     d["B_design"], d["Q"], d["R"], d["P"], d["K"],
                     MpcSettings(**{k: v for k, v in cfg.items() if k != "feedforward"}), target)
    mpc.offset_free_fallback = fallback
    return model_fed(mpc, cfg, ctx)
