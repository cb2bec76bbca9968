"""Real-time-iteration MPC on the bilinear lifted predictor (Koopman NMPC after Folkestad and Burdick, 2021).

The open-loop predictor of ``identify/model.npz`` is bilinear in the lifted state and the input
(:mod:`pipeline.bilinear`), and it predicts best re-lifted every step (``evaluate.relift_steps:
1``): the state map

    x+ = F(x, u) = C (A Xi(x) + B u + N [(Xi_S(x) - z_S*) kron (u - u*), quad(u - u*)]),

its predicted quaternion normalised (``unit_quaternion``). The linear controllers
(:mod:`pipeline.lqr_control`, :mod:`pipeline.mpc`) use one ``(A, B)`` of a control model; this
controller uses ``F``. Each step it takes one Gauss-Newton (SQP) iteration of

    min_u  sum_{j=1}^{N-1} |G_j (x_j - x_ref,j)|_Q^2 + |x_N - x_ref,N|_P^2 + sum_{j=0}^{N-1} |u_j - u_ref,j|_R^2
    s.t.   x_{j+1} = F(x_j, u_j),  x_0 = x,  u_min <= u_j <= u_max  (the motor limits, hard),

the real-time iteration (Diehl et al., 2005): the previous plan shifted by one step is rolled out
through ``F`` from the measured state, ``F`` is linearised along it (``dF/dx = C (A + dN/dz)
dXi/dx``, the lifting's Jacobian by central differences; ``dF/du = C (B + dN/du)``), and the
resulting time-varying QP in the input corrections is condensed (states eliminated) and solved;
its first move is applied and the corrected plan is the next step's guess. ``G_j`` maps the state
difference to the physical error ``[dp, dv, dtheta, domega]`` at step ``j``'s reference attitude
(:func:`error_factors`); ``Q``, ``R`` are the design's; ``P`` is the DARE solution of the LQR on
``F``'s linearisation at hover (on its stabilisable part). Everything is expressed in the frame
the lifting is evaluated in (a heading-frame lifting: the current reference's). ``u_ref`` is the
model's own feedforward (:func:`pipeline.targets.feedforward` on the bilinear predictor) unless
``feedforward: flatness``; the reference state comes from the flat outputs by kinematics.

Why the state and not the lifted coordinates: the LQR of the predictor's lifted hover
linearisation, the natural tail of an MPC in ``z``, is unstable on the vehicle (``|lambda|`` 2.6
in the body rates on experiment=improved's predictor: it leans on lifted directions no state has),
and an MPC in ``z`` with it recovered none of four large-offset hovers in 3 s; re-lifted, the four
came within 3 cm.

On a model linear in the state (no bilinear terms, identity observables, ``unit_quaternion``
off) the linearisation is exact and the QP is the linear MPC's (:class:`pipeline.mpc.KoopmanMPC`
without move blocking) plus the model's residual on the reference, so on a reference the model
can follow the first moves are equal, which the tests check.

Solving: the unconstrained minimiser (one batched Cholesky solve) is taken when it respects the
limits; otherwise OSQP, one solver per vehicle whose Hessian values are updated each step
(the sparsity pattern, a dense upper triangle, is fixed), warm-started from the previous step's
shifted duals and the zero correction (the shifted plan). Fallback, when OSQP does not report
``solved`` or the rollout leaves the finite numbers: the rest of the previous plan, shifted and
clipped, while one is left; then the clipped LQR ``u_ref - K (x - x_ref)`` of the tail.
:class:`~pipeline.mpc.MpcStats` counts every case. Solve times stay in memory (``solve_times``,
``step_times``), never in an artifact.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from pipeline.bilinear import Bilinear
from pipeline.control_design import PHYSICAL_DIM, _psd_sqrt_factor, check_weight, design_lqr
from pipeline.controller_registry import ControllerContext, register
from pipeline.controllers import clip_thrusts
from pipeline.dynamics import QuadrotorParams, hover_state
from pipeline.errors import ConfigError
from pipeline.lqr_control import align_quaternions
from pipeline.model import KoopmanModel
from pipeline.mpc import MpcStats
from pipeline.observables import Lifting, to_frame
from pipeline.rotation import quat_conjugate, quat_multiply
from pipeline.state import ANGULAR_VELOCITY, INPUT_DIM, POSITION, QUATERNION, STATE_DIM, VELOCITY
from pipeline.targets import check_source, feedforward, model_hover_input, physical_weight
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

#: Bound violation (N) up to which the unconstrained minimiser counts as feasible.
_FEASIBILITY_TOL = 1e-12
#: Perturbation of each state coordinate in the lifting's central differences.
_FD_STEP = 1e-6


def state_difference(x: Array, x_ref: Array) -> Array:
    """``x - x_ref`` (..., 13) with the quaternion of ``x`` on ``x_ref``'s hemisphere (``q`` and ``-q`` are one attitude)."""
    flip = np.einsum("...i,...i->...", x[..., QUATERNION], x_ref[..., QUATERNION]) < 0
    d = x - x_ref
    d[..., QUATERNION] = np.where(flip[..., None], -x[..., QUATERNION] - x_ref[..., QUATERNION], d[..., QUATERNION])
    return d


@dataclass(frozen=True)
class BilinearMpcSettings:
    """Parameters of :class:`BilinearMPC` (config group ``controller``, ``type: bilinear_mpc``).

    Attributes
    ----------
    horizon
        Prediction steps ``N`` (the QP has ``4 N`` variables).
    iterations
        Gauss-Newton iterations per control step (1: the real-time iteration).
    unit_quaternion
        Put each predicted quaternion back on the unit sphere before it is lifted again (as the
        re-lifted open-loop prediction does; the linearisation includes the projection). Off,
        the rollout of a model linear in the state is linear.
    feedforward
        Where ``u_ref`` comes from: ``model`` (:func:`pipeline.targets.feedforward` on the
        bilinear predictor) or ``flatness`` (the reference's, from the vehicle's parameters).
    eps_abs, eps_rel, max_iter, polishing, adaptive_rho_interval
        OSQP settings, as :class:`pipeline.mpc.MpcSettings`.
    """

    horizon: int = 20
    iterations: int = 1
    feedforward: str = "model"
    unit_quaternion: bool = True
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 4000
    polishing: bool = False
    adaptive_rho_interval: int = 25

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an out-of-range value."""
        for key in ("horizon", "iterations", "max_iter", "adaptive_rho_interval"):
            value = getattr(self, key)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ConfigError(key, f"must be an integer >= 1, got {value!r}")
        for key in ("eps_abs", "eps_rel"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(key, f"must be > 0, got {value}")
        check_source(self.feedforward)

    def osqp_settings(self) -> dict[str, Any]:
        """Keyword arguments of ``osqp.OSQP.setup``."""
        return {"eps_abs": float(self.eps_abs), "eps_rel": float(self.eps_rel),
                "max_iter": int(self.max_iter), "polishing": bool(self.polishing),
                "adaptive_rho_interval": int(self.adaptive_rho_interval),
                "warm_starting": True, "verbose": False}


def error_factors(C: Array, Q_sqrt: Array, q_ref: Array) -> Array:
    """``L`` (..., 12, p) with ``|L (z - z_ref)|^2`` the physical cost ``e^T Q_phys e`` to first order.

    ``Q_sqrt`` (12, 12) is a square root of ``Q_phys`` (``Q_sqrt^T Q_sqrt = Q_phys``); the
    attitude rows are ``2 vec(q_ref^* (x) C_q dz)`` at each reference attitude ``q_ref`` (..., 4)
    (:func:`pipeline.control_design.physical_state_map` for a batch of attitudes).
    """
    q = np.asarray(q_ref, np.float64)
    eye = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    left = np.swapaxes(quat_multiply(np.broadcast_to(quat_conjugate(q)[..., None, :], eye.shape), eye), -1, -2)
    G = np.empty(q.shape[:-1] + (PHYSICAL_DIM, C.shape[1]))
    G[..., 0:3, :] = C[POSITION]
    G[..., 3:6, :] = C[VELOCITY]
    G[..., 6:9, :] = 2.0 * left[..., 1:, :] @ C[QUATERNION]
    G[..., 9:12, :] = C[ANGULAR_VELOCITY]
    return Q_sqrt @ G


@dataclass(frozen=True)
class BilinearPredictor:
    """The model the RTI-MPC plans with: ``z+ = A z + B u + N [...]`` (the bilinear terms),
    ``x = C z``, on ``lifting``'s coordinates, re-lifted every step.

    ``A`` (p, p), ``B`` (p, 4) per N, ``C`` (13, p).
    """

    A: Array
    B: Array
    C: Array
    lifting: Lifting
    bilinear: Bilinear

    @classmethod
    def of(cls, model: KoopmanModel) -> "BilinearPredictor":
        """The prediction model of ``model`` with its bilinear terms."""
        p = model.predictor
        return cls(p.A, p.B, p.C, p.lifting, model.bilinear)


class BilinearMPC:
    """Real-time-iteration MPC on the bilinear lifted predictor, motor limits as hard constraints.

    Follows :class:`~pipeline.controllers.Controller` plus ``preview(reference)`` and ``freeze``
    (as :class:`pipeline.mpc.KoopmanMPC`).

    Parameters
    ----------
    params
        Vehicle parameters (the motor limits only).
    predictor
        The bilinear predictor (:class:`BilinearPredictor`).
    Q_phys : (12, 12) array_like
        Weight on the physical error ``[dp, dv, dtheta, domega]``.
    R : (4, 4) array_like
        Weight on ``u - u_ref``, 1/N^2.
    settings
        :class:`BilinearMpcSettings`.
    """

    def __init__(self, params: QuadrotorParams, predictor: BilinearPredictor, Q_phys: ArrayLike, R: ArrayLike,
                 settings: BilinearMpcSettings) -> None:
        settings.validate()
        self.params, self.settings = params, settings
        self.A, self.B, self.C = (np.asarray(a, np.float64) for a in (predictor.A, predictor.B, predictor.C))
        self.lifting: Lifting = predictor.lifting
        self.bilinear: Bilinear = predictor.bilinear
        Qp = check_weight("Q", Q_phys, (PHYSICAL_DIM, PHYSICAL_DIM), definite=False)
        self.R = check_weight("R", R, (INPUT_DIM, INPUT_DIM), definite=True)
        w, v = np.linalg.eigh(Qp)
        self._Q_sqrt = np.sqrt(np.maximum(w, 0.0))[:, None] * v.T  # square, as the attitude rows need
        self.u_hover = model_hover_input(self.A, self.B, self.C, self.lifting.constant_column)
        # The tail: the LQR of the re-lifted map's linearisation at hover (in the state), on its
        # stabilisable part, with the same weights.
        x_h = hover_state()[None]
        A_h, B_h, _ = self._jacobians(x_h, self.u_hover[None])
        design = design_lqr(A_h[0], B_h[0], np.eye(STATE_DIM), Qp, self.R, None, uncontrollable="exclude")
        self._P_sqrt = _psd_sqrt_factor(design.P) @ design.T  # T^T P T = P_sqrt^T P_sqrt (P may be singular)
        self.K = design.lifted_gain  # (4, 13): the fallback u_ref - K (x - x_ref)
        self._ff_weight = physical_weight(self.C, Qp)
        self.stats = MpcStats()
        #: Wall-clock seconds of each OSQP solve and of each whole step (in memory only).
        self.solve_times: list[float] = []
        self.step_times: list[float] = []
        self.reset(0)

    # -- flight bookkeeping --------------------------------------------------------------------

    def reset(self, n_vehicles: int) -> None:
        """Forget plans and solvers; :meth:`preview` must follow before the first call."""
        N, m = int(self.settings.horizon), INPUT_DIM
        self._n = n_vehicles
        self._ref: Reference | None = None
        self._solvers: list[osqp.OSQP | None] = [None] * n_vehicles
        self._duals = np.zeros((n_vehicles, N * m))
        self._plan = np.zeros((n_vehicles, N, m))
        self._plan_age = np.full(n_vehicles, N)  # no plan yet
        self._frozen = np.zeros(n_vehicles, dtype=bool)
        self._k = 0

    def freeze(self, frozen: NDArray[np.bool_]) -> None:
        """Stop planning for the flights ``frozen`` (K,) (diverged)."""
        self._frozen = np.asarray(frozen, dtype=bool).copy()

    def preview(self, reference: Reference) -> None:
        """Bind the reference of the next flight and its input (model feedforward or flatness)."""
        if reference.n_flights != self._n:
            raise ValueError(f"BilinearMPC was reset for {self._n} vehicles, got {reference.n_flights}")
        N = int(self.settings.horizon)
        u_ref = reference.u
        if self.settings.feedforward == "model":
            u_ref = feedforward(self.A, self.B, self.lifting, reference.x, self._ff_weight, self.u_hover,
                                bilinear=self.bilinear)
        pad = lambda a: np.concatenate([a, np.repeat(a[:, -1:], N, axis=1)], axis=1)  # noqa: E731
        self._x_ref, self._u_ref = pad(reference.x), pad(u_ref)
        self._plan[:] = self._u_ref[:, :N]
        self._ref = reference

    # -- the re-lifted predictor along a plan -----------------------------------------------------

    def _step(self, x: Array, u: Array) -> Array:
        """``x+ = C f(Xi(x), u)`` (K, 13) (with ``unit_quaternion`` its quaternion normalised)."""
        return self._next(self.lifting(x), u)

    def _next(self, z: Array, u: Array, normalise: bool = True) -> Array:
        z_next = z @ self.A.T + u @ self.B.T
        if self.bilinear.n_columns:
            z_next = z_next + self.bilinear.term(z, u)
        out = z_next @ self.C.T
        if normalise and self.settings.unit_quaternion:
            out[:, QUATERNION] /= np.linalg.norm(out[:, QUATERNION], axis=-1, keepdims=True)
        return out

    def _jacobians(self, x: Array, u: Array) -> tuple[Array, Array, Array]:
        """``d x+ / d x`` (K, 13, 13), ``d x+ / d u`` (K, 13, 4) and ``x+`` (K, 13) of ``C f(Xi(x), u)``
        (the lifting by central differences, from one batched lifting; ``f`` analytically)."""
        K, n = x.shape
        eye = _FD_STEP * np.eye(n)
        pert = np.concatenate([x[:, None] + eye, x[:, None] - eye], axis=1).reshape(-1, n)
        lifted = self.lifting(np.concatenate([x, pert]))
        z = lifted[:K]
        dz = lifted[K:].reshape(K, 2, n, -1)
        J = np.swapaxes(dz[:, 0] - dz[:, 1], 1, 2) / (2 * _FD_STEP)  # (K, p, 13)
        Az, Bz = self.A, self.B
        if self.bilinear.n_columns:
            Az = Az + self.bilinear.state_jacobian(z, u)
            Bz = Bz + self.bilinear.input_jacobian(z, u)
        raw = self._next(z, u, normalise=False)
        Ax = self.C @ (Az @ J)
        Bx = np.array(np.broadcast_to(self.C @ Bz, (K,) + (self.C.shape[0], Bz.shape[-1])))
        if not self.settings.unit_quaternion:
            return Ax, Bx, raw
        # The normalisation's derivative (I - q q^T) / |q| on the quaternion rows: the linearised
        # map stays tangent to the unit sphere the rollout stays on.
        q = raw[:, QUATERNION]
        norm = np.linalg.norm(q, axis=-1, keepdims=True)
        unit = q / norm
        proj = (np.eye(4)[None] - unit[:, :, None] * unit[:, None, :]) / norm[:, :, None]
        Ax[:, QUATERNION] = proj @ Ax[:, QUATERNION]
        Bx[:, QUATERNION] = proj @ Bx[:, QUATERNION]
        x_next = raw.copy()
        x_next[:, QUATERNION] = unit
        return Ax, Bx, x_next

    def condense(self, x0: Array, x_ref: Array, u_ref: Array, u_bar: Array, L: Array
                 ) -> tuple[Array, Array, Array]:
        """The QP in the input corrections ``dU`` (K, N m) about the plan ``u_bar`` (K, N, m).

        ``x_ref`` (K, N+1, 13) and ``u_ref`` (K, N, m) are the reference (in the frame the
        lifting is evaluated in), ``L`` (K, N+1, 12, 13) the stage error factors at each
        reference attitude (the last is replaced by the terminal weight). Returns the Hessian
        ``H`` (K, N m, N m) and gradient ``g`` (K, N m) of ``1/2 dU^T H dU + g^T dU``, and the
        rollout ``x_bar`` (K, N+1, 13).
        """
        K, N, m = u_bar.shape
        n, e = x0.shape[1], L.shape[2]
        x_bar = np.empty((K, N + 1, n))
        x_bar[:, 0] = x0
        # gam = d x_j / d U (K, 13, N m), built forward; the weighted rows of every step stacked
        # into M, so that H = M^T M (+ R) and g = M^T r: a Gauss-Newton model of the cost.
        gam = np.zeros((K, n, N * m))
        rows = (N - 1) * e + self._P_sqrt.shape[0]
        M = np.empty((K, rows, N * m))
        r = np.empty((K, rows))
        for j in range(N):
            Aj, Bj, x_bar[:, j + 1] = self._jacobians(x_bar[:, j], u_bar[:, j])
            if j:
                gam[:, :, :j * m] = Aj @ gam[:, :, :j * m]
            gam[:, :, j * m:(j + 1) * m] = Bj
            Lj = L[:, j + 1] if j < N - 1 else np.broadcast_to(self._P_sqrt, (K,) + self._P_sqrt.shape)
            at = slice(j * e, j * e + Lj.shape[1])
            M[:, at] = Lj @ gam
            r[:, at] = np.einsum("ken,kn->ke", Lj, state_difference(x_bar[:, j + 1], x_ref[:, j + 1]))
        Mt = np.swapaxes(M, 1, 2)
        H = Mt @ M + np.kron(np.eye(N), self.R)[None]
        g = (Mt @ r[..., None])[..., 0] + ((u_bar - u_ref) @ self.R).reshape(K, N * m)
        return H + np.swapaxes(H, 1, 2), 2.0 * g, x_bar

    # -- one control step ------------------------------------------------------------------------

    def _in_frame(self, x: Array, anchor: Array) -> Array:
        return x if self.lifting.frame == "world" else to_frame(x, anchor)

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        """Motor thrusts (K, 4), N, within the limits: the first move of each vehicle's corrected plan."""
        if self._ref is None:
            raise RuntimeError("BilinearMPC: preview(reference) must be called after reset")
        start = time.perf_counter()
        N, m, k, p = int(self.settings.horizon), INPUT_DIM, self._k, self.params
        K = x.shape[0]
        anchor = ref.x
        u_ref = self._u_ref[:, k:k + N]
        # Everything in the frame the lifting is evaluated in (the current reference's heading frame).
        x0 = self._in_frame(align_quaternions(x, anchor), anchor)
        many = np.repeat(anchor, N + 1, axis=0)
        x_ref = self._in_frame(align_quaternions(self._x_ref[:, k:k + N + 1].reshape(K * (N + 1), -1), many),
                               many).reshape(K, N + 1, -1)
        L = error_factors(np.eye(STATE_DIM), self._Q_sqrt, x_ref[..., QUATERNION])
        # The guess: the previous plan shifted by one step, its last input repeated.
        u_bar = np.concatenate([self._plan[:, 1:], self._plan[:, -1:]], axis=1)
        u_bar = np.where((self._plan_age < N)[:, None, None], u_bar, u_ref)
        lo_all, hi_all = p.motor_thrust_min, p.thrust_max
        active = ~self._frozen
        self.stats.steps += int(active.sum())
        fallback = np.zeros(K, dtype=bool)
        for _ in range(int(self.settings.iterations)):
            H, g, _ = self.condense(x0, x_ref, u_ref, u_bar, L)
            lo = (lo_all - u_bar).reshape(K, -1)
            hi = (hi_all - u_bar).reshape(K, -1)
            finite = np.all(np.isfinite(H), axis=(1, 2)) & np.all(np.isfinite(g), axis=1)
            dU = np.zeros((K, N * m))
            try:
                chol = np.linalg.cholesky(np.where(finite[:, None, None], H, np.eye(N * m)))
                y = np.linalg.solve(chol, -np.where(finite[:, None], g, 0.0)[..., None])
                dU = np.linalg.solve(np.swapaxes(chol, 1, 2), y)[..., 0]
            except np.linalg.LinAlgError:
                finite[:] = False
            ok = finite & np.all((dU >= lo - _FEASIBILITY_TOL) & (dU <= hi + _FEASIBILITY_TOL), axis=1)
            self.stats.unconstrained += int((ok & active).sum())
            for i in np.flatnonzero(~ok & active):
                solved = self._solve(i, H[i], g[i], lo[i], hi[i]) if finite[i] else None
                if solved is None:
                    fallback[i] = True
                else:
                    dU[i] = solved
            u_bar = np.clip(u_bar + dU.reshape(K, N, m), lo_all, hi_all)
        u = u_bar[:, 0].copy()
        for i in np.flatnonzero(fallback & active):
            age = self._plan_age[i] + 1
            if age < N:
                u[i] = self._plan[i, age]
                self.stats.fallback_plan += 1
            else:
                u[i] = u_ref[i, 0] - self.K @ state_difference(x0[i:i + 1], x_ref[i:i + 1, 0])[0]
                self.stats.fallback_lqr += 1
        keep = ~fallback
        self._plan[keep] = u_bar[keep]
        self._plan_age[keep] = 0
        self._plan_age[fallback] += 1
        self._k += 1
        self.step_times.append(time.perf_counter() - start)
        return clip_thrusts(u, p)

    def _solve(self, i: int, H: Array, g: Array, lo: Array, hi: Array) -> Array | None:
        """OSQP solution of vehicle ``i``'s QP, or None when OSQP does not report solved."""
        n = H.shape[0]
        # The dense upper triangle, column by column (OSQP's CSC order): a fixed sparsity pattern,
        # so later steps update the values only (explicit zeros kept).
        cols = np.repeat(np.arange(n), np.arange(1, n + 1))
        rows = np.concatenate([np.arange(c + 1) for c in range(n)])
        values = H[rows, cols]
        solver = self._solvers[i]
        if solver is None:
            solver = osqp.OSQP()
            indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
            solver.setup(sp.csc_matrix((values, rows, indptr), shape=(n, n)), g,
                         sp.identity(n, format="csc"), lo, hi, **self.settings.osqp_settings())
            self._solvers[i] = solver
        else:
            solver.update(Px=values, q=g, l=lo, u=hi)
        m = INPUT_DIM
        prev = self._duals[i]
        solver.warm_start(x=np.zeros(n), y=np.concatenate([prev[m:], prev[-m:]]))
        start = time.perf_counter()
        res = solver.solve(raise_error=False)
        self.solve_times.append(time.perf_counter() - start)
        self.stats.qp_solves += 1
        self.stats.status[str(res.info.status)] += 1
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            return None
        sol = np.asarray(res.x, dtype=np.float64)
        self._duals[i] = np.asarray(res.y, dtype=np.float64)
        violation = float(max(np.max(lo - sol), np.max(sol - hi), 0.0))
        self.stats.max_bound_violation = max(self.stats.max_bound_violation, violation)
        return np.clip(sol, lo, hi)


def _check(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    BilinearMpcSettings(**cfg).validate()


@register("bilinear_mpc", check=_check)
def _build(cfg: Mapping[str, Any], ctx: ControllerContext) -> BilinearMPC:
    d = ctx.design
    return BilinearMPC(ctx.params, BilinearPredictor.of(KoopmanModel.from_arrays(dict(ctx.model))), d["Q_physical"], d["R"],
                       BilinearMpcSettings(**cfg))
