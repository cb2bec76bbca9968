"""Online Koopman: recursive EDMDc with forgetting and safeguards, and the LQR redesigned in flight.

:class:`RecursiveEDMDc` is the least-squares problem of :func:`pipeline.regression.fit`
(``y ~ K phi`` with ``phi = [z, u]``, or ``[z, u, bilinear products]`` for the predictor) solved
one snapshot at a time, in square-root information form: it keeps the estimate and the
upper-triangular square root ``R`` of the information matrix (the Gram of the weighted,
column-scaled regressors), updated by one Givens sweep per snapshot, O(q^2). No covariance or
inverse is propagated (its gain comes from ``R`` by two triangular solves each time), so nothing
loses symmetry or definiteness; at forgetting 1 the estimate is, to rounding, the batch least
squares of the same snapshots.

Forgetting discounts old data so the model follows a vehicle that changes:

- ``exponential``: every snapshot's weight shrinks by ``lambda`` per update. Directions the data
  stop exciting lose their information too, and with it the estimate's anchor (covariance
  wind-up: a vehicle holding still for 10 s at lambda = 0.99 keeps e^-10 of it).
- ``directional`` (default; Kulhavy 1987): only the information along the incoming regressor is
  discounted, so directions the flight does not excite keep what the prior and earlier data
  said about them.

Safeguards (:class:`RecursiveSettings`, each a config value):

- excitation test: a snapshot whose scaled regressor has moved less than ``min_excitation``
  (RMS per column) from the last one folded in is skipped, forgetting included: a vehicle
  holding still keeps its model and its information unchanged;
- bounded change: the row is down-weighted so that the coefficients change by at most
  ``max_change`` (Frobenius norm in scaled units) per snapshot;
- covariance resets: when the factor's conditioning passes ``reset_condition``, or the scaled
  a-priori error passes ``reset_error``, the information is reset to the prior weight around the
  current estimate.

:class:`OnlineKoopmanLQR` (controller type ``online_lqr``) flies the Koopman-LQR with such a
model per vehicle, redesigns the gain every ``redesign_every`` steps from the current estimate
(Hewer's iteration warm-started from the gain in use, :func:`warm_dlqr`) and swaps it in
``apply_after`` steps later, only if the closed loop on the new model passes the stability check;
otherwise the last good design stays.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
import json
import math
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import blas

from pipeline.control_design import check_weight, deviation_model, dlqr, lifted_state_weight, physical_state_map
from pipeline.controller_registry import ControllerContext, register
from pipeline.controllers import clip_thrusts
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError, ModelError
from pipeline.lqr_control import align_quaternions
from pipeline.observables import Lifting
from pipeline.state import INPUT_DIM
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

FORGETTING_MODES: tuple[str, ...] = ("directional", "exponential")
# The Givens sweeps themselves: the public wrappers' batching layer costs more than the sweep at
# these sizes (50 us of 70 at q = 18).
_qr_update = getattr(scipy.linalg.qr_update, "__wrapped__", scipy.linalg.qr_update)
_qr_insert = getattr(scipy.linalg.qr_insert, "__wrapped__", scipy.linalg.qr_insert)
# A start from snapshots needs R's diagonal above this fraction of its largest entry (full rank).
_RANK_TOL = 1e-12
#: What :meth:`RecursiveEDMDc.update` did with a snapshot (the keys of its ``counts``).
OUTCOMES: tuple[str, ...] = ("updated", "limited", "unexcited", "non_finite", "reset")


@dataclass(frozen=True)
class RecursiveSettings:
    """Forgetting and safeguards of :class:`RecursiveEDMDc` (config keys of the same names).

    Attributes
    ----------
    forgetting
        ``lambda`` in (0, 1]: the weight of a snapshot one update old; 1 keeps every snapshot
        (the batch fit). Memory ``1 / (1 - lambda)`` updates.
    mode
        ``"directional"`` or ``"exponential"`` forgetting (module docstring).
    prior_weight
        Weight of the prior (the identified model) in snapshots of unit scaled regressor: the
        initial factor is ``sqrt(prior_weight) [I, Theta_0]``. Also the weight a reset restores.
    min_excitation
        Excitation test: RMS change of the scaled regressor since the last snapshot folded in
        below which a snapshot is skipped; 0 folds every one in.
    max_change
        Largest Frobenius norm of the change of the scaled coefficients per snapshot (the row is
        down-weighted to meet it); ``inf`` leaves every row at weight 1.
    reset_condition
        Reset when ``(max |R_ii| / min |R_ii|)^2`` over the regressor block (a lower bound of the
        information matrix's condition number) exceeds this.
    reset_error
        Reset when the RMS scaled a-priori one-step error of a snapshot exceeds this (an abrupt
        change: the old information then only slows the new fit); ``inf`` never.
    """

    forgetting: float = 0.95
    mode: str = "directional"
    prior_weight: float = 1000.0
    min_excitation: float = 1e-6
    max_change: float = math.inf
    reset_condition: float = 1e12
    reset_error: float = math.inf

    def validate(self) -> None:
        """Raise :class:`ConfigError` keyed by the first invalid field."""
        if not (isinstance(self.forgetting, (int, float)) and 0.0 < self.forgetting <= 1.0):
            raise ConfigError("forgetting", f"must be in (0, 1], got {self.forgetting!r}")
        if self.mode not in FORGETTING_MODES:
            raise ConfigError("mode", f"unknown forgetting mode {self.mode!r}; valid: {', '.join(FORGETTING_MODES)}")
        if not (isinstance(self.prior_weight, (int, float)) and 0.0 < self.prior_weight < math.inf):
            raise ConfigError("prior_weight", f"must be a finite number > 0, got {self.prior_weight!r}")
        if not (isinstance(self.min_excitation, (int, float)) and 0.0 <= self.min_excitation < math.inf):
            raise ConfigError("min_excitation", f"must be a finite number >= 0, got {self.min_excitation!r}")
        for key in ("max_change", "reset_error"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and value > 0.0):
                raise ConfigError(key, f"must be > 0 (inf: off), got {value!r}")
        if not (isinstance(self.reset_condition, (int, float)) and self.reset_condition > 1.0):
            raise ConfigError("reset_condition", f"must be > 1 (inf: off), got {self.reset_condition!r}")


def _scales(name: str, value: ArrayLike | None, size: int) -> Array:
    if value is None:
        return np.ones(size)
    s = np.asarray(value, dtype=np.float64).reshape(-1)
    if s.shape != (size,) or not np.all(np.isfinite(s)) or not np.all(s > 0):
        raise ValueError(f"{name}: must be ({size},) finite numbers > 0, got {s!r}")
    return s


class RecursiveEDMDc:
    """Least squares ``y ~ K phi`` updated one snapshot at a time (module docstring).

    The state is the scaled estimate ``Theta`` (q, p) and the upper-triangular square root
    ``R`` (q, q) of the information matrix ``Lambda = R^T R`` (the weighted Gram of the scaled
    regressors, ``P = Lambda^-1``). Both forgettings and the new row are one rank-one change of
    ``Lambda`` along ``phi``, so a snapshot costs one Givens sweep of ``R`` (row insertion, or a
    rank-one factor update when information is removed, :func:`scipy.linalg.qr_insert` /
    :func:`scipy.linalg.qr_update`) and two triangular solves:

    - exponential: ``Lambda+ = lambda Lambda + w phi phi^T``;
    - directional: ``Lambda+ = Lambda - (1 - lambda) phi phi^T / h + w phi phi^T`` with
      ``h = phi^T P phi``: the information about ``phi^T theta`` shrinks by ``lambda``, every
      direction orthogonal to ``phi`` keeps its own (Kulhavy 1987);
    - ``Theta+ = Theta + w g e^T / (lambda + w h)``, ``g = P phi``, ``e = y - Theta^T phi``
      (forgetting alone never moves the estimate; in both modes it maps ``P phi`` to
      ``P phi / lambda``), w the row weight of the change bound.

    ``P`` is never formed: ``g`` and ``h`` come from ``R`` by two triangular solves, so the
    estimate cannot drift from a covariance that lost its symmetry or definiteness.

    Parameters
    ----------
    n_in
        ``q``: regressor length (lifted state, inputs and any bilinear products).
    n_out
        ``p``: output length (the lifted successor).
    settings
        :class:`RecursiveSettings`.
    scale_in, scale_out
        (q,), (p,) column scales (units of each column, e.g. its RMS on the training data): the
        estimator works on ``[phi / scale_in, y / scale_out]``, which makes ``prior_weight``,
        ``min_excitation``, ``max_change`` and ``reset_error`` unit-free. Default 1.
    prior
        (p, q) coefficients ``K_0`` of a prior model weighted ``settings.prior_weight``.
    snapshots
        ``(Phi (M, q), Y (M, p))`` to start from instead of a prior: their least squares, by a
        Householder QR of the scaled data (M >= q, full column rank).

    Attributes
    ----------
    counts
        How many snapshots had each outcome of :data:`OUTCOMES` ("reset" counts resets).
    """

    def __init__(self, n_in: int, n_out: int, settings: RecursiveSettings | None = None,
                 scale_in: ArrayLike | None = None, scale_out: ArrayLike | None = None,
                 prior: ArrayLike | None = None,
                 snapshots: tuple[ArrayLike, ArrayLike] | None = None) -> None:
        self.settings = RecursiveSettings() if settings is None else settings
        self.settings.validate()
        if n_in < 1 or n_out < 1:
            raise ValueError(f"need n_in >= 1 and n_out >= 1, got {n_in}, {n_out}")
        if (prior is None) == (snapshots is None):
            raise ValueError("give exactly one of prior and snapshots")
        self.q, self.p = int(n_in), int(n_out)
        self.scale_in = _scales("scale_in", scale_in, self.q)
        self.scale_out = _scales("scale_out", scale_out, self.p)
        self._R = np.zeros((self.q, self.q), order="F")
        self._theta = np.zeros((self.q, self.p), order="F")  # Fortran order: BLAS updates it in place
        self._inv_in, self._inv_out = 1.0 / self.scale_in, 1.0 / self.scale_out
        self._eye = np.eye(self.q, order="F")
        self._last: Array | None = None
        self.counts = dict.fromkeys(OUTCOMES, 0)
        #: RMS scaled a-priori one-step error of the last snapshot folded in.
        self.last_error = math.nan
        if prior is not None:
            prior = np.asarray(prior, dtype=np.float64)
            if prior.shape != (self.p, self.q) or not np.all(np.isfinite(prior)):
                raise ValueError(f"prior: must be finite ({self.p}, {self.q}), got shape {prior.shape}")
            self._theta[:] = (prior * self.scale_in / self.scale_out[:, None]).T
            self.reset()
            self._started()
            return
        phi, y = (np.asarray(a, dtype=np.float64) for a in snapshots)
        if phi.ndim != 2 or phi.shape[1] != self.q or y.shape != (phi.shape[0], self.p):
            raise ValueError(f"snapshots: expected (M, {self.q}) and (M, {self.p}), got {phi.shape}, {y.shape}")
        factor = np.linalg.qr(np.hstack([phi / self.scale_in, y / self.scale_out]), mode="r")
        diag = np.abs(np.diagonal(factor)[:self.q]) if factor.shape[0] >= self.q else np.zeros(1)
        if phi.shape[0] < self.q or not diag.min() > _RANK_TOL * diag.max():
            raise ModelError(f"snapshots: {phi.shape[0]} rows of rank below q = {self.q} cannot determine the fit")
        self._R[:] = factor[:self.q, :self.q]
        self._theta[:] = scipy.linalg.solve_triangular(factor[:self.q, :self.q], factor[:self.q, self.q:])
        self._started()

    def _started(self) -> None:
        self._theta_start = self._theta.copy()
        self._theta_start_norm = max(float(np.linalg.norm(self._theta)), np.finfo(np.float64).tiny)

    # -- the estimate ------------------------------------------------------------------------

    @property
    def factor(self) -> Array:
        """``R`` (q, q), ``R^T R`` the information matrix of the scaled regressors (a copy)."""
        return self._R.copy()

    @property
    def information(self) -> Array:
        """``R^T R`` (q, q): the weighted scaled regressors' Gram (information) matrix."""
        return self._R.T @ self._R

    def coefficients(self) -> Array:
        """``K`` (p, q) in the columns' own units: ``y ~ K phi``."""
        return (self._theta * self.scale_out / self.scale_in[:, None]).T

    @property
    def theta(self) -> Array:
        """The scaled estimate ``Theta`` (q, p), ``y / scale_out ~ Theta^T (phi / scale_in)`` (a copy)."""
        return self._theta.copy()

    @property
    def change(self) -> float:
        """``||Theta - Theta_0||_F / ||Theta_0||_F``: how far the estimate has moved from where it
        started (the prior or the starting snapshots' fit)."""
        return float(np.linalg.norm(self._theta - self._theta_start)) / self._theta_start_norm

    def reset(self) -> None:
        """Information back to ``prior_weight`` times the identity (scaled units); the estimate stays."""
        self._R[:] = math.sqrt(self.settings.prior_weight) * self._eye
        self._last = None

    # -- one snapshot --------------------------------------------------------------------------

    def update(self, phi: ArrayLike, y: ArrayLike) -> str:
        """Fold in the snapshot ``y ~ K phi`` (phi (q,), y (p,)); returns its outcome.

        ``"unexcited"`` (the excitation test skipped it: nothing changed), ``"non_finite"``
        (skipped), ``"limited"`` (folded in at a weight below 1 by the change bound) or
        ``"updated"``; a reset that followed is counted under ``"reset"`` as well.
        """
        st = self.settings
        phi_s = np.asarray(phi, dtype=np.float64) * self._inv_in
        y_s = np.asarray(y, dtype=np.float64) * self._inv_out
        if self._last is not None and st.min_excitation > 0.0:
            step = phi_s - self._last
            if math.sqrt(float(step @ step) / self.q) < st.min_excitation:
                return self._count("unexcited")
        lam = st.forgetting
        a = blas.dtrsv(self._R, phi_s, trans=1)
        g = blas.dtrsv(self._R, a)
        h = float(a @ a)
        e = y_s - phi_s @ self._theta
        ee = float(e @ e)
        # Nothing has changed yet; a non-finite entry makes h or ee non-finite (an overflow too).
        if not math.isfinite(h + ee):
            return self._count("non_finite")
        if h == 0.0:  # phi = 0 carries no information
            return self._count("unexcited")
        weight = self._weight(g, e, h, lam)
        blas.dger(weight / (lam + weight * h), g, e, a=self._theta, overwrite_a=1)
        if st.mode == "exponential":
            if lam < 1.0:
                self._R *= math.sqrt(lam)
            self._insert(math.sqrt(weight) * phi_s)
        else:
            # Lambda + (w - (1 - lambda) / h) phi phi^T = R^T (I + (w h - (1 - lambda)) u u^T) R, u = a / |a|
            sigma = weight * h - (1.0 - lam)
            if sigma >= 0.0:
                self._insert(math.sqrt(sigma / h) * phi_s)
            else:
                root = math.sqrt(h)
                _, self._R = _qr_update(self._eye.copy(), self._R, ((math.sqrt(1.0 + sigma) - 1.0) / root) * a,
                                        phi_s / root, overwrite_qruv=True, check_finite=False)
        self._last = phi_s
        outcome = self._count("limited" if weight < 1.0 else "updated")
        self.last_error = math.sqrt(ee / self.p)
        if self.last_error > st.reset_error or self._condition() > st.reset_condition:
            self.reset()
            self._count("reset")
        return outcome

    def _insert(self, row: Array) -> None:
        """``R <- `` the triangular factor of ``[R; row]`` (one Givens sweep)."""
        _, r_new = _qr_insert(self._eye, self._R, row, self.q, "row", check_finite=False)
        self._R = np.asfortranarray(r_new[:self.q])

    def _count(self, outcome: str) -> str:
        self.counts[outcome] += 1
        return outcome

    def _weight(self, g: Array, e: Array, h: float, lam: float) -> float:
        """Row weight in (0, 1] that keeps the change of the scaled coefficients within
        ``max_change``: with weight w it is ``w g e^T / (lambda + w h)``, whose norm
        ``w G / (lambda + w h)`` (``G = |g| |e|``) grows with w towards ``G / h``."""
        bound = self.settings.max_change
        if bound == math.inf:
            return 1.0
        big = float(np.linalg.norm(g) * np.linalg.norm(e))
        if big <= bound * (lam + h):
            return 1.0
        return bound * lam / (big - bound * h)

    def _condition(self) -> float:
        diag = np.abs(self._R.diagonal())
        return float((diag.max() / diag.min()) ** 2)


# --------------------------------------------------------------------------------------------
# redesign in flight
# --------------------------------------------------------------------------------------------

def _spectral_radius(M: Array) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def warm_dlqr(A: Array, B: Array, Q: Array, R: Array, K0: Array | None = None, tol: float = 1e-10,
              max_iter: int = 30) -> tuple[Array, Array, int]:
    """Discrete LQR gain by Hewer's iteration (policy iteration) warm-started from ``K0``.

    Each step solves the Lyapunov equation of the closed loop ``A - B K`` and improves the gain
    ``K <- (R + B^T P B)^-1 B^T P A``; from a stabilising ``K0`` every iterate stabilises and the
    iteration converges quadratically to the DARE solution (Hewer 1971), so a gain designed on
    a nearby model needs a few solves. Without a stabilising ``K0``, or when it does not
    converge in ``max_iter`` steps, the DARE is solved from scratch (:func:`pipeline.control_design.dlqr`).

    Parameters
    ----------
    A, B : (n, n), (n, m) arrays
    Q, R : (n, n), (m, m) arrays
        PSD state and PD input weights.
    K0 : (m, n) array, optional
        Warm start.
    tol
        Stop when ``||K_new - K||_F <= tol max(1, ||K||_F)``.
    max_iter
        Most Lyapunov solves before the cold DARE.

    Returns
    -------
    K, P, iterations
        The gain (m, n), the DARE solution (n, n) and the Lyapunov solves used (0: cold DARE).

    Raises
    ------
    ModelError
        The DARE has no stabilising solution.
    """
    if K0 is not None and np.all(np.isfinite(K0)) and _spectral_radius(A - B @ K0) < 1.0:
        K = K0
        for it in range(1, max_iter + 1):
            closed = A - B @ K
            P = scipy.linalg.solve_discrete_lyapunov(closed.T, Q + K.T @ R @ K)
            P = 0.5 * (P + P.T)
            bp = B.T @ P
            K_new = np.linalg.solve(R + bp @ B, bp @ A)
            if not np.all(np.isfinite(K_new)):
                break
            step = float(np.linalg.norm(K_new - K))
            K = K_new
            if step <= tol * max(1.0, float(np.linalg.norm(K))):
                return K, P, it
    lqr = dlqr(A, B, Q, R)
    return lqr.K, lqr.P, 0


@dataclass(frozen=True)
class OnlineSettings:
    """Parameters of :class:`OnlineKoopmanLQR` (controller type ``online_lqr``): the recursive
    fit's (:class:`RecursiveSettings`) and the redesign's.

    Attributes
    ----------
    redesign_every
        ``N``: steps between redesigns (>= 1).
    apply_after
        Steps from a redesign (the data it used) to the swap of its gain (>= 1): the design is
        computed off the control path, which never waits for it.
    max_closed_loop_radius
        Stability check: a new gain is swapped in only when the spectral radius of its closed
        loop on the new model is below this (< 1); otherwise the last good design stays.
    feedforward
        Add the input that cancels the model's one-step error on the reference,
        ``-(B^T P B + R)^-1 B^T P T (A z_ref + B u_ref - z_ref+)``: what the updated model
        knows about a changed hover thrust (a payload, a weak motor) reaches the command.
    """

    recursive: RecursiveSettings = field(default_factory=RecursiveSettings)
    redesign_every: int = 10
    apply_after: int = 1
    max_closed_loop_radius: float = 0.99999
    feedforward: bool = True

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "OnlineSettings":
        """From the flat option of ``conf/controller/online_lqr.yaml`` (both groups of keys)."""
        names = {f.name for f in fields(RecursiveSettings)}
        own = {f.name for f in fields(cls)} - {"recursive"}
        unknown = sorted(set(cfg) - names - own)
        if unknown:
            raise ConfigError(unknown[0], "unknown parameter of online_lqr")
        return cls(RecursiveSettings(**{k: _number_or_text(v) for k, v in cfg.items() if k in names}),
                   **{k: v for k, v in cfg.items() if k in own})

    def validate(self) -> None:
        """Raise :class:`ConfigError` keyed by the first invalid field."""
        self.recursive.validate()
        for key in ("redesign_every", "apply_after"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ConfigError(key, f"must be an integer >= 1, got {value!r}")
        if not (isinstance(self.max_closed_loop_radius, (int, float)) and 0.0 < self.max_closed_loop_radius <= 1.0):
            raise ConfigError("max_closed_loop_radius", f"must be in (0, 1], got {self.max_closed_loop_radius!r}")
        if not isinstance(self.feedforward, (bool, np.bool_)):
            raise ConfigError("feedforward", f"must be true or false, got {self.feedforward!r}")


def _number_or_text(value: Any) -> Any:
    """YAML's ``.inf`` arrives as a float already; a quoted ``"inf"`` is accepted too."""
    return math.inf if isinstance(value, str) and value.strip().lower() in ("inf", ".inf") else value


@dataclass
class OnlineStats:
    """Counts of what the online controller did over a flight batch (deterministic).

    ``snapshots`` by outcome (:data:`OUTCOMES`); ``redesigns`` attempted, ``swaps`` made,
    ``refused`` (the stability check or the DARE failed: the last good design stayed) with the
    reasons, ``lyapunov_solves`` of the warm-started iterations and ``cold_dare`` fallbacks.
    """

    snapshots: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    redesigns: int = 0
    swaps: int = 0
    refused: int = 0
    refusals: dict[str, int] = field(default_factory=dict)
    lyapunov_solves: int = 0
    cold_dare: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        return {"snapshots": dict(self.snapshots), "redesigns": self.redesigns, "swaps": self.swaps,
                "refused": self.refused, "refusals": dict(sorted(self.refusals.items())),
                "lyapunov_solves": self.lyapunov_solves, "cold_dare": self.cold_dare}


@dataclass(frozen=True)
class Design:
    """One accepted design of one vehicle: its model and the gain and feedforward built on it.

    Attributes
    ----------
    A, B : (p, p), (p, 4) arrays
        The lifted model.
    K : (4, n) array
        Gain on the design coordinates ``T (z - z_ref)``.
    P : (n, n) array
        DARE solution.
    feedforward : (4, n) array
        ``(B_d^T P B_d + R)^-1 B_d^T P``: thrusts that cancel a one-step model error ``T r``.
    radius : float
        Spectral radius of ``A_d - B_d K``.
    """

    A: Array
    B: Array
    K: Array
    P: Array
    feedforward: Array
    radius: float


class Redesigner:
    """Builds and checks the design of a lifted model ``(A, B)``: the LQR of its deviation model
    with the fixed weights of the offline design.

    Parameters
    ----------
    C : (13, p) array
        The lifting's state selection.
    constant_column
        The lifting's constant observable (removed, :func:`pipeline.control_design.deviation_model`).
    Q_phys : (12, 12) array
        Physical state weight of the offline design.
    R : (4, 4) array
        Input weight.
    max_radius
        The stability check's bound on the closed-loop spectral radius.
    """

    def __init__(self, C: Array, constant_column: int | None, Q_phys: Array, R: Array, max_radius: float) -> None:
        p = C.shape[1]
        _, _, self.T = deviation_model(np.eye(p), np.zeros((p, INPUT_DIM)), constant_column)
        self.Q = lifted_state_weight(Q_phys, physical_state_map(C) @ self.T.T)
        self.R = check_weight("R", R, (INPUT_DIM, INPUT_DIM), definite=True)
        self.max_radius = float(max_radius)

    def design(self, A: Array, B: Array, K0: Array | None) -> tuple[Design | None, str, int]:
        """The design of ``(A, B)`` warm-started from ``K0``, or None with the reason it was
        refused; and the Lyapunov solves used (0 for a cold DARE)."""
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            return None, "non-finite model", 0
        A_d, B_d = self.T @ A @ self.T.T, self.T @ B
        try:
            K, P, solves = warm_dlqr(A_d, B_d, self.Q, self.R, K0)
        except (ModelError, np.linalg.LinAlgError, ValueError):
            return None, "no stabilising DARE solution", 0
        radius = _spectral_radius(A_d - B_d @ K)
        if not radius < self.max_radius:
            return None, "closed-loop spectral radius above the bound", solves
        bp = B_d.T @ P
        return Design(A, B, K, P, np.linalg.solve(self.R + bp @ B_d, bp), radius), "", solves


def _model_scales(model: Mapping[str, Any], p: int) -> tuple[Array | None, Array | None]:
    """Column RMS of the identified model's training data (``info`` of ``identify/model.npz``),
    or None where it does not record them."""
    try:
        info = json.loads(str(model["info"]))
        s_in = np.asarray(info["scale_z_rms"] + info["scale_u_rms"], dtype=np.float64)
        s_out = np.asarray(info["scale_z_next_rms"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        return None, None
    if s_in.shape != (p + INPUT_DIM,) or s_out.shape != (p,) or not (np.all(s_in > 0) and np.all(s_out > 0)):
        return None, None
    return s_in, s_out


class OnlineKoopmanLQR:
    """Koopman-LQR whose model is refitted in flight and whose gain is redesigned every N steps.

    Per vehicle of the batch: a :class:`RecursiveEDMDc` of the controllers' lifted model,
    started from the identified one, fed each step with the snapshot the last step produced
    (``[Xi(x_k), u_k] -> Xi(x_k+1)``, both lifted in ``x_k``'s frame); every ``redesign_every``
    steps a :class:`Redesigner` design of the current estimate, swapped in ``apply_after`` steps
    later when it passes the stability check. The law is the Koopman-LQR's,
    ``u = u_ref + u_ff - K T (Xi(x) - Xi(x_ref))``, clipped, with the feedforward ``u_ff`` of
    :class:`OnlineSettings`. Follows :class:`~pipeline.controllers.Controller` with ``preview``
    (the next reference sample, for the feedforward) and ``freeze``.

    Parameters
    ----------
    params
        Vehicle parameters (motor limits).
    lifting
        The controllers' lifting.
    A, B : (p, p), (p, 4) array_like
        The identified model (the prior).
    C : (13, p) array_like
        State selection of the lifting.
    Q_phys, R : (12, 12), (4, 4) array_like
        The offline design's weights.
    settings
        :class:`OnlineSettings`.
    scale_in, scale_out
        Column scales of the regression (:class:`RecursiveEDMDc`).
    K0 : (4, n) array_like, optional
        The offline gain, warm start of the first design.

    Attributes
    ----------
    stats
        :class:`OnlineStats` of the batch flown since the last reset.
    trace
        Per step (list of (K,) arrays): ``change`` (Frobenius norm of the scaled estimate's change
        from the prior, relative to the prior's), ``error`` (RMS scaled a-priori one-step error of
        the snapshot folded in, NaN where none), ``error_frozen`` (the identified model's error on
        the same snapshot) and ``radius`` (closed-loop spectral radius of the design in use, on
        its model).
    """

    def __init__(self, params: QuadrotorParams, lifting: Lifting, A: ArrayLike, B: ArrayLike, C: ArrayLike,
                 Q_phys: ArrayLike, R: ArrayLike, settings: OnlineSettings,
                 scale_in: ArrayLike | None = None, scale_out: ArrayLike | None = None,
                 K0: ArrayLike | None = None) -> None:
        settings.validate()
        self.params, self.lifting, self.settings = params, lifting, settings
        self.A0, self.B0 = np.asarray(A, np.float64), np.asarray(B, np.float64)
        self.p = self.A0.shape[0]
        self._prior = np.hstack([self.A0, self.B0])
        self._scale_in, self._scale_out = scale_in, scale_out
        self.redesigner = Redesigner(np.asarray(C, np.float64), lifting.constant_column,
                                     np.asarray(Q_phys, np.float64), np.asarray(R, np.float64),
                                     settings.max_closed_loop_radius)
        k0 = None if K0 is None else np.asarray(K0, np.float64)
        if k0 is not None and k0.shape != (INPUT_DIM, self.redesigner.T.shape[0]):
            k0 = None  # a design on other coordinates (excluded modes) cannot warm-start this one
        initial, reason, _ = self.redesigner.design(self.A0, self.B0, k0)
        if initial is None:
            raise ModelError(f"online_lqr: the identified model has no acceptable design ({reason})")
        self.initial = initial
        self.reset(0)

    def reset(self, n_vehicles: int) -> None:
        """A fresh model per vehicle (the prior), the initial design, no pending swaps."""
        st = self.settings
        self._n = n_vehicles
        self.models = [RecursiveEDMDc(self.p + INPUT_DIM, self.p, st.recursive, self._scale_in, self._scale_out,
                                      prior=self._prior) for _ in range(n_vehicles)]
        self.designs: list[Design] = [self.initial] * n_vehicles
        self._pending: list[tuple[int, Design] | None] = [None] * n_vehicles
        self._frozen = np.zeros(n_vehicles, dtype=bool)
        self._prev: tuple[Array, Array, Array] | None = None
        self._ref: Reference | None = None
        self._k = 0
        self._stack()
        self.stats = OnlineStats()
        self.trace: dict[str, list[Array]] = {"change": [], "error": [], "error_frozen": [], "radius": []}

    def preview(self, reference: Reference) -> None:
        """Bind the reference of the next flight (its next sample feeds the feedforward)."""
        if reference.n_flights != self._n:
            raise ValueError(f"OnlineKoopmanLQR was reset for {self._n} vehicles, got {reference.n_flights}")
        self._ref = reference

    def freeze(self, frozen: NDArray[np.bool_]) -> None:
        """Stop learning and redesigning for the flights ``frozen`` (K,) (diverged)."""
        self._frozen = np.asarray(frozen, dtype=bool).copy()

    def _stack(self) -> None:
        T = self.redesigner.T
        self._gain = np.stack([d.K @ T for d in self.designs]) if self._n else np.zeros((0, INPUT_DIM, self.p))
        self._ff = np.stack([d.feedforward @ T for d in self.designs]) if self._n else self._gain.copy()
        self._A = np.stack([d.A for d in self.designs]) if self._n else np.zeros((0, self.p, self.p))
        self._B = np.stack([d.B for d in self.designs]) if self._n else np.zeros((0, self.p, INPUT_DIM))

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        st, k = self.settings, self._k
        active = np.flatnonzero(~self._frozen)
        error, error_frozen = np.full(self._n, np.nan), np.full(self._n, np.nan)
        if self._prev is not None:
            z_prev, u_prev, x_prev = self._prev
            y = self.lifting.lift(x, x_prev)
            phi = np.concatenate([z_prev, u_prev], axis=1)
            for i in active:
                model = self.models[i]
                resets = model.counts["reset"]
                outcome = model.update(phi[i], y[i])
                self.stats.snapshots[outcome] += 1
                self.stats.snapshots["reset"] += model.counts["reset"] - resets
                if outcome in ("updated", "limited"):
                    error[i] = model.last_error
                    frozen = (y[i] - self._prior @ phi[i]) * model._inv_out
                    error_frozen[i] = math.sqrt(float(frozen @ frozen) / self.p)
        if k > 0 and k % st.redesign_every == 0:
            self._redesign(active, k)
        swapped = False
        for i in active:
            pending = self._pending[i]
            if pending is not None and pending[0] <= k:
                self.designs[i], self._pending[i] = pending[1], None
                self.stats.swaps += 1
                swapped = True
        if swapped:
            self._stack()
        z_ref = self.lifting.lift(ref.x, ref.x)
        e = self.lifting.lift(align_quaternions(x, ref.x), ref.x) - z_ref
        u = ref.u - np.einsum("kij,kj->ki", self._gain, e)
        if st.feedforward:
            if self._ref is None:
                raise RuntimeError("OnlineKoopmanLQR: preview(reference) must be called after reset")
            x_next = self._ref.x[:, min(k + 1, self._ref.n_steps)]
            r = (np.einsum("kij,kj->ki", self._A, z_ref) + np.einsum("kij,kj->ki", self._B, ref.u)
                 - self.lifting.lift(x_next, ref.x))
            u = u - np.einsum("kij,kj->ki", self._ff, r)
        u = clip_thrusts(u, self.params)
        self._prev = (self.lifting.lift(x, x), u, x)
        self._k += 1
        self.trace["change"].append(np.array([m.change for m in self.models]))
        self.trace["error"].append(error)
        self.trace["error_frozen"].append(error_frozen)
        self.trace["radius"].append(np.array([d.radius for d in self.designs]))
        return u

    def _redesign(self, active: NDArray[np.intp], k: int) -> None:
        for i in active:
            self.stats.redesigns += 1
            coef = self.models[i].coefficients()
            design, reason, solves = self.redesigner.design(coef[:, :self.p], coef[:, self.p:], self.designs[i].K)
            self.stats.lyapunov_solves += solves
            if design is None:
                self.stats.refused += 1
                self.stats.refusals[reason] = self.stats.refusals.get(reason, 0) + 1
                continue
            self.stats.cold_dare += solves == 0
            self._pending[i] = (k + self.settings.apply_after, design)


def _check_online(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    try:
        OnlineSettings.from_config(cfg).validate()
    except TypeError as err:
        raise ConfigError("online_lqr", str(err)) from err


@register("online_lqr", check=_check_online)
def _build_online(cfg: Mapping[str, Any], ctx: ControllerContext) -> OnlineKoopmanLQR:
    model, design = ctx.model, ctx.design
    scale_in, scale_out = _model_scales(model, np.asarray(model["A"]).shape[0])
    return OnlineKoopmanLQR(ctx.params, ctx.lifting, model["A"], model["B"], model["C"], design["Q_physical"],
                            design["R"], OnlineSettings.from_config(cfg), scale_in, scale_out, design.get("K"))
