"""LQR design for the identified lifted (Koopman) model ``z+ = A z + B u``, ``x = C z``.

The paper (section "Linear Quadratic Regulator Meets Koopman Linearization") weights the 12
physical states with ``Q = 1e3 I`` and the four thrusts with ``R = I``, checks controllability
and observability of the identified pairs, and compares the spectra of ``A`` and ``A - B K``
with the unit circle. This module does that with explicit matrices, python-control style:

* :func:`dlqr` -- the discrete LQR (via :func:`control.dlqr`) with its DARE residual;
* :func:`pbh_report`, :func:`kalman_rank`, :func:`controllability_report` -- numerical
  controllability / observability per mode (PBH) and the Kalman rank test for comparison;
* :func:`deviation_model` -- removes the constant observable, which no controller can move;
* :func:`physical_state_map`, :func:`lifted_state_weight` -- carry the physical weight onto
  the lifted state through the coordinates that hold the state;
* :func:`design_lqr` -- all of the above in order, stopping with a :class:`ModelError` that
  names the offending modes when the model is not stabilisable or not detectable; on request
  (``uncontrollable="exclude"``) it instead splits the uncontrollable marginal modes off with an
  ordered real Schur form and designs on the stabilisable remainder.

Units follow :mod:`pipeline.state`: positions m, velocities m/s, attitude rad (small angle),
body rates rad/s, thrusts N. One step of the model is one sample period of the data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import ConfigError, ModelError
from pipeline.rotation import quat_conjugate, quat_multiply
from pipeline.state import ANGULAR_VELOCITY, POSITION, QUATERNION, STATE_DIM, VELOCITY
from pipeline.lazy import lazy_import

# Imported on first use: a stage that is up to date never needs them.
control = lazy_import("control")
scipy_linalg = lazy_import("scipy.linalg")

Array = NDArray[np.float64]

#: Number of physical (weighted) state deviations: position, velocity, attitude, body rate.
PHYSICAL_DIM = 12

#: ``|lambda| >= 1 - UNIT_CIRCLE_SLACK`` counts as marginal or unstable: an eigenvalue that is 1
#: in exact arithmetic (an integrator, the constant) comes out of ``eig`` as 1 - 1e-15 or so.
UNIT_CIRCLE_SLACK = 1e-9

#: Values of ``design_lqr(..., uncontrollable=...)``: what to do with marginal/unstable modes
#: that fail the PBH controllability test.
UNCONTROLLABLE_POLICIES = ("error", "exclude")

_SYMMETRY_RTOL = 1e-10
# Eigenvalues of a PSD matrix assembled in floating point (G^T Q G) scatter around zero by
# ~n eps ||Q||; this tolerance accepts that scatter and nothing larger.
_PSD_RTOL = 1e-10
_PD_RTOL = 1e-12

KALMAN_CAVEAT = (
    "The Kalman matrix [B, AB, ..., A^(n-1) B] mixes powers up to A^(n-1); at n ~ 35 its "
    "singular values span more decades than float64 resolves, so its numerical rank is "
    "unreliable both ways. Decide with the PBH margins."
)
PBH_NORMALISATION = (
    "controllability margin = sigma_min([A - lambda I, B]) / ||[A, B]||_2, "
    "observability margin = sigma_min([A - lambda I; C]) / ||[A; C]||_2 "
    "(relative distance to a system in which the mode is uncontrollable / unobservable)"
)


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------

def _matrix(name: str, value: ArrayLike) -> Array:
    """``value`` as a finite 2-D float64 array; a non-finite model is unusable, not a bug."""
    m = np.asarray(value, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError(f"{name}: must be a 2-D array, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ModelError(f"{name}: contains non-finite entries")
    return m


def _is_marginal(lam: complex) -> bool:
    return abs(lam) >= 1.0 - UNIT_CIRCLE_SLACK


def _check_shape(name: str, m: Array, shape: tuple[int, int]) -> None:
    if m.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {m.shape}")


def check_weight(key: str, value: ArrayLike, shape: tuple[int, int], *, definite: bool) -> Array:
    """Symmetrised weight matrix after checking shape, finiteness, symmetry and PSD
    (``definite``: PD); every failure is a :class:`ConfigError` under ``key``."""
    w = np.asarray(value, dtype=np.float64)
    if w.shape != shape:
        raise ConfigError(key, f"expected shape {shape}, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ConfigError(key, "must be finite (contains NaN or inf)")
    scale = max(1.0, float(np.max(np.abs(w), initial=0.0)))
    asym = float(np.max(np.abs(w - w.T), initial=0.0))
    if asym > _SYMMETRY_RTOL * scale:
        raise ConfigError(key, f"not symmetric: max |{key} - {key}^T| = {asym:.3g}")
    sym = 0.5 * (w + w.T)
    eig = np.linalg.eigvalsh(sym)
    lo = float(eig[0])
    norm = max(float(np.max(np.abs(eig))), 1.0)
    if definite and lo <= _PD_RTOL * norm:
        raise ConfigError(key, f"not positive definite: min eigenvalue {lo:.3g}")
    if not definite and lo < -_PSD_RTOL * norm:
        raise ConfigError(key, f"not positive semi-definite: min eigenvalue {lo:.3g}")
    return sym


def _model(A: ArrayLike, B: ArrayLike) -> tuple[Array, Array]:
    """``A`` (n, n) and ``B`` (n, m >= 1) as finite float64 arrays, or the error naming which."""
    A = _matrix("A", A)
    B = _matrix("B", B)
    n = A.shape[0]
    _check_shape("A", A, (n, n))
    if B.shape[0] != n or B.shape[1] < 1:
        raise ValueError(f"B: expected shape ({n}, m) with m >= 1, got {B.shape}")
    return A, B


def _check_tol(tol: float) -> float:
    if not np.isfinite(tol) or tol <= 0:
        raise ConfigError("tol", f"must be > 0, got {tol}")
    return float(tol)


def _psd_sqrt_factor(m: Array) -> Array:
    """``L`` (k, n) with ``L^T L = m`` for a symmetric PSD ``m`` (n, n); k = numerical rank."""
    w, v = np.linalg.eigh(m)
    keep = w > _PSD_RTOL * max(float(np.max(np.abs(w), initial=0.0)), 1.0)
    return np.sqrt(w[keep])[:, None] * v[:, keep].T


# --------------------------------------------------------------------------------------------
# LQR
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LqrResult:
    """Discrete LQR solution for ``x+ = A x + B u`` with the law ``u = -K x``.

    Attributes
    ----------
    K : (m, n) array
        Optimal gain.
    P : (n, n) array
        Stabilising DARE solution; the optimal cost from ``x0`` is ``x0^T P x0``.
    closed_loop_eigenvalues : (n,) complex array
        Eigenvalues of ``A - B K``.
    dare_residual : float
        ``||A^T P A - P - A^T P B (R + B^T P B)^-1 B^T P A + Q||_F / max(1, ||P||_F)``.
    """

    K: Array
    P: Array
    closed_loop_eigenvalues: NDArray[np.complex128]
    dare_residual: float


def dare_residual(A: Array, B: Array, Q: Array, R: Array, P: Array) -> float:
    """Relative residual of ``P`` in the discrete algebraic Riccati equation.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    Q : (n, n) array
    R : (m, m) array
    P : (n, n) array
        Candidate solution.

    Returns
    -------
    float
        ``||A^T P A - P - A^T P B (R + B^T P B)^-1 B^T P A + Q||_F / max(1, ||P||_F)``.
    """
    pa = P @ A
    pb = P @ B
    gain_term = (A.T @ pb) @ np.linalg.solve(R + B.T @ pb, pb.T @ A)
    res = A.T @ pa - P - gain_term + Q
    return float(np.linalg.norm(res) / max(1.0, np.linalg.norm(P)))


def dlqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> LqrResult:
    """Infinite-horizon discrete LQR: minimise ``sum_k x_k^T Q x_k + u_k^T R u_k``.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix (one sample period).
    B : (n, m) array_like
        Input matrix.
    Q : (n, n) array_like
        State weight, symmetric positive semi-definite.
    R : (m, m) array_like
        Input weight, symmetric positive definite.

    Returns
    -------
    LqrResult
        Gain ``K`` (m, n) of ``u = -K x``, DARE solution, closed-loop eigenvalues, residual.

    Raises
    ------
    ValueError
        A shape does not fit (the message starts with the argument's name).
    ConfigError
        ``Q`` is not symmetric PSD or ``R`` not symmetric PD (key ``"Q"`` / ``"R"``).
    ModelError
        The DARE has no stabilising solution (e.g. an unstable or unit-circle mode without
        input coupling), or the solver returned a gain that does not stabilise ``A``.
    """
    A, B = _model(A, B)
    n = A.shape[0]
    Q = check_weight("Q", Q, (n, n), definite=False)
    R = check_weight("R", R, (B.shape[1], B.shape[1]), definite=True)
    try:
        K, P, eig = control.dlqr(A, B, Q, R)
    except np.linalg.LinAlgError as exc:
        raise ModelError(
            f"DARE has no stabilising solution ({exc}); some unstable or unit-circle mode is "
            "uncontrollable or unobservable through Q (see pbh_report)"
        ) from exc
    K = np.asarray(K, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    eig = np.asarray(eig, dtype=np.complex128)
    radius = float(np.max(np.abs(eig)))
    if radius >= 1.0:
        raise ModelError(
            f"LQR gain does not stabilise the model: closed-loop spectral radius {radius:.6f}"
        )
    return LqrResult(K=K, P=P, closed_loop_eigenvalues=eig,
                     dare_residual=dare_residual(A, B, Q, R, P))


# --------------------------------------------------------------------------------------------
# controllability / observability
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModeMargin:
    """PBH margins of one eigenvalue of ``A``.

    Attributes
    ----------
    eigenvalue : complex
    controllability : float
        ``sigma_min([A - lambda I, B]) / ||[A, B]||_2``; 0 for an exactly uncontrollable mode.
    observability : float or None
        ``sigma_min([A - lambda I; C]) / ||[A; C]||_2``; None when no ``C`` was given.
    ctrb_coordinate : int
        Largest entry of the left singular vector of ``[A - lambda I, B]`` for its smallest
        singular value: the lifted coordinate the (least) controllable direction lives on.
    obsv_coordinate : int or None
        Likewise for the right singular vector of ``[A - lambda I; C]`` (the mode's shape).
    tol : float
        Threshold the margins are judged against.
    """

    eigenvalue: complex
    controllability: float
    observability: float | None
    ctrb_coordinate: int
    obsv_coordinate: int | None
    tol: float

    @property
    def magnitude(self) -> float:
        """``|lambda|``."""
        return abs(self.eigenvalue)

    @property
    def marginal(self) -> bool:
        """Whether the mode is on or outside the unit circle (``|lambda| >= 1 - slack``)."""
        return _is_marginal(self.eigenvalue)

    @property
    def controllable(self) -> bool:
        """Controllability margin above ``tol``."""
        return self.controllability > self.tol

    @property
    def observable(self) -> bool | None:
        """Observability margin above ``tol`` (None without ``C``)."""
        return None if self.observability is None else self.observability > self.tol

    def describe(self, margin: str, names: Sequence[str] | None = None) -> str:
        """One-line text, e.g. ``lambda=1.0000+0.0000j (|lambda|=1.0000, PBH margin 3e-17)``.

        Parameters
        ----------
        margin
            ``"controllability"`` or ``"observability"``: which margin (and coordinate) to show.
        names
            Names of the lifted coordinates; adds ``mostly '<name>'``.
        """
        value = self.controllability if margin == "controllability" else self.observability
        coord = self.ctrb_coordinate if margin == "controllability" else self.obsv_coordinate
        lam = self.eigenvalue
        where = f", mostly '{names[coord]}'" if names is not None and coord is not None else ""
        shown = "n/a" if value is None else f"{value:.1g}"
        return (f"lambda={lam.real:.4f}{lam.imag:+.4f}j (|lambda|={self.magnitude:.4f}, "
                f"PBH margin {shown}{where})")

    def to_dict(self, names: Sequence[str] | None = None) -> dict[str, Any]:
        """JSON-ready form; coordinates as names when ``names`` is given, else indices."""
        def label(i: int | None) -> str | int | None:
            return names[i] if names is not None and i is not None else i

        return {
            "eigenvalue": [float(self.eigenvalue.real), float(self.eigenvalue.imag)],
            "abs": float(self.magnitude),
            "controllability_margin": float(self.controllability),
            "observability_margin": None if self.observability is None
            else float(self.observability),
            "ctrb_coordinate": label(self.ctrb_coordinate),
            "obsv_coordinate": label(self.obsv_coordinate),
            "controllable": self.controllable,
            "observable": self.observable,
        }


def _smallest_singular(m: NDArray[Any], left: bool) -> tuple[float, int]:
    """Smallest singular value of a wide (``left``) or tall ``m``, and the largest entry of
    its left (resp. right) singular vector."""
    u, s, vh = np.linalg.svd(m, full_matrices=False)
    vec = u[:, -1] if left else vh[-1]
    return float(s[-1]), int(np.argmax(np.abs(vec)))


def pbh_report(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike | None = None,
    *,
    tol: float = 1e-9,
    unstable_only: bool = True,
) -> list[ModeMargin]:
    """Popov-Belevitch-Hautus test on each eigenvalue of ``A``.

    A mode ``lambda`` is uncontrollable iff ``[A - lambda I, B]`` loses row rank and
    unobservable iff ``[A - lambda I; C]`` loses column rank. The smallest singular value,
    relative to ``||[A, B]||_2`` (resp. ``||[A; C]||_2``), is how far (in relative spectral
    norm) the model is from one in which that mode is uncontrollable (unobservable); it does
    not need powers of ``A``, unlike the Kalman test, so it stays meaningful at n ~ 35.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (k, n) array_like, optional
        Output (or weight factor) matrix; without it only controllability is tested.
    tol : float
        A margin ``<= tol`` flags the mode as (numerically) uncontrollable / unobservable.
    unstable_only : bool
        Only modes with ``|lambda| >= 1 - UNIT_CIRCLE_SLACK`` (those stabilisability and
        detectability are about); False: every eigenvalue.

    Returns
    -------
    list of ModeMargin
        One per eigenvalue (conjugates listed separately), in the order of ``eigvals``.
    """
    tol = _check_tol(tol)
    A = _matrix("A", A)
    n = A.shape[0]
    _check_shape("A", A, (n, n))
    B = _matrix("B", B)
    if B.shape[0] != n:
        raise ValueError(f"B: expected {n} rows, got shape {B.shape}")
    Cm = None if C is None else _matrix("C", C)
    if Cm is not None and Cm.shape[1] != n:
        raise ValueError(f"C: expected {n} columns, got shape {Cm.shape}")
    ab_norm = float(np.linalg.norm(np.hstack([A, B]), 2))
    ac_norm = None if Cm is None else float(np.linalg.norm(np.vstack([A, Cm]), 2))
    eye = np.eye(n)
    out = []
    for lam in np.linalg.eigvals(A).astype(np.complex128):
        if unstable_only and not _is_marginal(lam):
            continue
        shifted = A - lam * eye
        s_c, i_c = _smallest_singular(np.hstack([shifted, B]), left=True)
        s_o: float | None = None
        i_o: int | None = None
        if Cm is not None:
            s_o, i_o = _smallest_singular(np.vstack([shifted, Cm]), left=False)
            s_o = s_o / ac_norm if ac_norm else 0.0
        out.append(ModeMargin(
            eigenvalue=complex(lam),
            controllability=s_c / ab_norm if ab_norm else 0.0,
            observability=s_o,
            ctrb_coordinate=i_c,
            obsv_coordinate=i_o,
            tol=tol,
        ))
    return out


@dataclass(frozen=True)
class KalmanRank:
    """Numerical rank of the Kalman matrix ``[B, AB, ..., A^(n-1) B]``.

    Attributes
    ----------
    rank : int
        Number of singular values ``> tol * sigma_max``.
    dim : int
        ``n``; full rank means controllable in exact arithmetic.
    singular_values : (min(n, n m),) array
        Descending.
    """

    rank: int
    dim: int
    singular_values: Array

    @property
    def full_rank(self) -> bool:
        """``rank == dim``."""
        return self.rank == self.dim

    @property
    def sigma_ratio(self) -> float:
        """``sigma_min / sigma_max`` of the Kalman matrix (0 if it is zero)."""
        s = self.singular_values
        return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def kalman_rank(A: ArrayLike, B: ArrayLike, *, tol: float = 1e-9) -> KalmanRank:
    """Kalman controllability rank test (observability: pass ``A.T, C.T``).

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    tol : float
        Relative threshold on the singular values.

    Returns
    -------
    KalmanRank
        See :data:`KALMAN_CAVEAT` before trusting it for n beyond ~10.
    """
    tol = _check_tol(tol)
    A = _matrix("A", A)
    B = _matrix("B", B)
    n = A.shape[0]
    _check_shape("A", A, (n, n))
    if B.shape[0] != n:
        raise ValueError(f"B: expected {n} rows, got shape {B.shape}")
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    s = np.linalg.svd(np.hstack(blocks), compute_uv=False)
    rank = int(np.sum(s > tol * s[0])) if s.size and s[0] > 0 else 0
    return KalmanRank(rank=rank, dim=n, singular_values=s)


def controllability_report(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    tol: float = 1e-9,
    *,
    names: Sequence[str] | None = None,
    n_least: int = 5,
) -> dict[str, Any]:
    """JSON-ready controllability / observability summary of ``(A, B, C)``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (k, n) array_like
    tol : float
        PBH margin threshold and Kalman relative rank threshold.
    names : sequence of n str, optional
        Lifted coordinate names, used to label the modes' dominant coordinates.
    n_least : int
        How many least controllable / observable modes (over all eigenvalues) to list.

    Returns
    -------
    dict
        ``dim``, ``tol``, ``pbh_normalisation``; ``kalman`` (controllability and observability
        rank, ``sigma_min/sigma_max`` and the caveat); ``marginal_modes`` (PBH margins of every
        ``|lambda| >= 1``); ``least_controllable`` / ``least_observable`` (sorted ascending by
        margin); ``stabilizable`` / ``detectable`` (every marginal mode's margin > ``tol``).
    """
    A = _matrix("A", A)
    Cm = _matrix("C", C)
    if names is not None and len(names) != A.shape[0]:
        raise ValueError(f"names: expected {A.shape[0]} names, got {len(names)}")
    modes = pbh_report(A, B, Cm, tol=tol, unstable_only=False)
    marginal = [md for md in modes if md.marginal]
    ctrb = kalman_rank(A, B, tol=tol)
    obsv = kalman_rank(A.T, Cm.T, tol=tol)
    by_ctrb = sorted(modes, key=lambda md: md.controllability)[:n_least]
    by_obsv = sorted(modes, key=lambda md: md.observability)[:n_least]
    return {
        "dim": int(A.shape[0]),
        "tol": float(tol),
        "pbh_normalisation": PBH_NORMALISATION,
        "kalman": {
            "controllability_rank": ctrb.rank,
            "observability_rank": obsv.rank,
            "controllability_sigma_ratio": ctrb.sigma_ratio,
            "observability_sigma_ratio": obsv.sigma_ratio,
            "caveat": KALMAN_CAVEAT,
        },
        "marginal_modes": [md.to_dict(names) for md in marginal],
        "least_controllable": [md.to_dict(names) for md in by_ctrb],
        "least_observable": [md.to_dict(names) for md in by_obsv],
        "stabilizable": all(md.controllable for md in marginal),
        "detectable": all(md.observable for md in marginal),
    }


# --------------------------------------------------------------------------------------------
# design coordinates and weights
# --------------------------------------------------------------------------------------------

def deviation_model(
    A: ArrayLike, B: ArrayLike, constant_column: int | None
) -> tuple[Array, Array, Array]:
    """Lifted model in deviation coordinates without the constant observable.

    Derivation. Let ``(z_ref, u_ref)`` be the reference and ``e = z - z_ref``,
    ``du = u - u_ref``. Subtracting ``z_ref+ = A z_ref + B u_ref + r`` (``r`` = 0 at an
    equilibrium of the model) from ``z+ = A z + B u`` gives ``e+ = A e + B du - r``. The
    constant observable ``z_c = 1`` has eigenvalue exactly 1 and no input coupling, so with it
    inside ``(A, B)`` is not stabilisable and the DARE has no stabilising solution. But
    ``e_c = 1 - 1 = 0`` on every trajectory, so the column ``A[:, c]`` -- the model's affine
    term -- multiplies zero (its effect cancelled against the reference), and ``e = T^T T e``
    with ``T`` the identity without row ``c``. Hence, exactly,
    ``T e+ = (T A T^T) (T e) + (T B) du - T r``: the design model drops row and column ``c``.
    Row ``c`` of the identified model (which should read ``z_c+ = z_c``) is discarded, since
    the constant's deviation is known to be zero.

    Parameters
    ----------
    A : (p, p) array_like
    B : (p, m) array_like
    constant_column : int or None
        Index of the constant observable in ``z``; None: no constant (``T`` is the identity).

    Returns
    -------
    A_design : (q, q) array
        ``T A T^T`` with ``q = p - 1`` (``p`` without a constant).
    B_design : (q, m) array
        ``T B``.
    T : (q, p) array
        Selection ``e_design = T e``; the lifted controller is ``u = u_ref - K T (z - z_ref)``.
    """
    A = _matrix("A", A)
    B = _matrix("B", B)
    p = A.shape[0]
    _check_shape("A", A, (p, p))
    if B.shape[0] != p:
        raise ValueError(f"B: expected {p} rows, got shape {B.shape}")
    T = np.eye(p)
    if constant_column is not None:
        if isinstance(constant_column, bool) or not 0 <= int(constant_column) < p:
            raise ValueError(f"constant_column: must be an index in [0, {p}), "
                             f"got {constant_column!r}")
        T = np.delete(T, int(constant_column), axis=0)
    return T @ A @ T.T, T @ B, T


def physical_state_map(C: ArrayLike, q_ref: ArrayLike | None = None) -> Array:
    """Map ``G`` (12, p) from lifted deviations to physical deviations ``[dp, dv, dtheta, domega]``.

    Position, velocity and body rate deviations are the corresponding rows of ``C``. The
    attitude deviation is the small-angle rotation vector of the error quaternion:
    ``q_err = q_ref^* (x) q = [1, dtheta / 2] + O(dtheta^2)``, and ``q_ref^* (x) q_ref = 1``,
    so to first order ``dtheta = 2 vec(q_ref^* (x) dq)`` with ``dq = C_q e``. About a hover
    (roll = pitch = 0, any yaw) ``dtheta`` equals the deviations of (roll, pitch, yaw) to
    first order; for ``q_ref = 1`` it is ``2 (q_x, q_y, q_z)``. The scalar part ``q_w`` gets
    no weight: its deviation is second order (``|q| = 1``).

    Parameters
    ----------
    C : (13, p) array_like
        Lifting's state selection, ``x = C z``.
    q_ref : (4,) array_like, optional
        Reference attitude (unit quaternion, scalar first); default the identity (hover, yaw 0).

    Returns
    -------
    G : (12, p) array
        Rows: p_x, p_y, p_z (m), v_x, v_y, v_z (m/s), dtheta_x, dtheta_y, dtheta_z (rad),
        omega_x, omega_y, omega_z (rad/s).
    """
    C = _matrix("C", C)
    if C.shape[0] != STATE_DIM:
        raise ValueError(f"C: expected {STATE_DIM} rows, got shape {C.shape}")
    q = np.array([1.0, 0.0, 0.0, 0.0]) if q_ref is None else np.asarray(q_ref, np.float64)
    if q.shape != (4,) or not np.isclose(np.linalg.norm(q), 1.0, rtol=0.0, atol=1e-9):
        raise ValueError(f"q_ref: must be a unit quaternion (4,), got {q!r}")
    # Column j of the left-multiplication matrix is q_ref^* (x) e_j.
    left = quat_multiply(np.broadcast_to(quat_conjugate(q), (4, 4)), np.eye(4)).T
    attitude = 2.0 * left[1:] @ C[QUATERNION]
    return np.vstack([C[POSITION], C[VELOCITY], attitude, C[ANGULAR_VELOCITY]])


def lifted_state_weight(Q_phys: ArrayLike, jacobian: ArrayLike) -> Array:
    """Weight ``Q_z = G^T Q_phys G`` (p, p) on the lifted state.

    The cost of a lifted deviation ``e`` is the physical cost of the deviation it carries,
    ``e^T Q_z e = (G e)^T Q_phys (G e)``; only the coordinates that hold the state are
    weighted (not "the first 12 entries of z").

    Parameters
    ----------
    Q_phys : (12, 12) array_like
        Symmetric PSD weight on ``[dp (m), dv (m/s), dtheta (rad), domega (rad/s)]``.
    jacobian : (12, p) array_like
        ``G`` mapping lifted deviations to physical ones (:func:`physical_state_map`).

    Returns
    -------
    Q_z : (p, p) array
        Symmetric PSD.

    Raises
    ------
    ConfigError
        ``Q_phys`` is not symmetric PSD (key ``"Q"``).
    """
    Qp = check_weight("Q", Q_phys, (PHYSICAL_DIM, PHYSICAL_DIM), definite=False)
    G = _matrix("jacobian", jacobian)
    if G.shape[0] != PHYSICAL_DIM:
        raise ValueError(f"jacobian: expected {PHYSICAL_DIM} rows, got shape {G.shape}")
    qz = G.T @ Qp @ G
    return 0.5 * (qz + qz.T)


# --------------------------------------------------------------------------------------------
# the whole design
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DesignResult:
    """Koopman-LQR design: ``u = u_ref - K T (z - z_ref)``.

    ``q`` is the deviation model's dimension (``p - 1`` with a constant observable, else
    ``p``); ``n = q - s`` is the design dimension, where ``s`` modes were excluded
    (``s = 0`` unless ``design_lqr(..., uncontrollable="exclude")`` found uncontrollable ones).

    Attributes
    ----------
    K : (m, n) array
        Gain in design coordinates.
    P : (n, n) array
        DARE solution.
    A_design, B_design : (n, n), (n, m) arrays
        Design model: the deviation model (:func:`deviation_model`), or with exclusion its
        stabilisable part ``(T22, Z2^T B_d)`` in Schur coordinates.
    Q, R : (n, n), (m, m) arrays
        Weights in design coordinates.
    T : (n, p) array
        ``e_design = T (z - z_ref)``; with exclusion ``Z2^T`` times the deviation selection.
    eig_open : (p,) complex array
        Eigenvalues of the identified ``A``.
    eig_closed : (q,) complex array
        Eigenvalues of the deviation closed loop ``A_d - B_d K T T_d^T``: those of
        ``A_design - B_design K`` followed by the excluded modes, which the gain cannot move.
    spectral_radius_open, spectral_radius_closed : float
        ``max |eig_open|``, ``max |eig_closed|`` (>= 1 when marginal modes were excluded).
    dare_residual : float
    report : dict
        JSON-ready: :func:`controllability_report` of the deviation model
        ``(A_d, B_d, C T_d^T)``; ``marginal_modes_through_weight`` (its PBH margins with
        ``Q_phys^(1/2) G T_d^T`` in place of ``C``, what the DARE needs) and
        ``design_marginal_modes_through_weight`` (the same for the design model);
        ``uncontrollable`` (the policy) and ``excluded_modes`` (PBH margins and description of
        each excluded mode, conjugates separately); ``constant_column`` and
        ``constant_row_residual`` (``max |[A, B][c] - [e_c, 0]|``, how far the identified
        constant row is from ``z_c+ = z_c``); ``lifted_dim``, ``deviation_dim``, ``design_dim``,
        the spectral radii, the DARE residual.
    """

    K: Array
    P: Array
    A_design: Array
    B_design: Array
    Q: Array
    R: Array
    T: Array
    eig_open: NDArray[np.complex128]
    eig_closed: NDArray[np.complex128]
    spectral_radius_open: float
    spectral_radius_closed: float
    dare_residual: float
    report: dict[str, Any]

    @property
    def lifted_gain(self) -> Array:
        """``K T`` (m, p): the gain acting on the full lifted deviation ``z - z_ref``."""
        return self.K @ self.T


def _schur_split(A: Array, modes: Sequence[ModeMargin]) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Ordered real Schur form ``A = Z S Z^T`` (q, q) with the unstabilisable modes leading.

    ``modes`` is ``pbh_report(A, ..., unstable_only=False)``, one entry per eigenvalue. The
    marginal modes that fail the controllability test, closed under conjugation (a real Schur
    form keeps a conjugate pair in one 2x2 block), are sorted to the top left: every
    eigenvalue LAPACK offers is classified by its nearest eigenvalue in ``modes``, because the
    two eigenvalue computations agree only to rounding. Returns ``S``, ``Z`` and the mask of
    the excluded entries of ``modes``; the first ``mask.sum()`` columns of ``Z`` span their
    invariant subspace.
    """
    eigs = np.array([md.eigenvalue for md in modes], dtype=np.complex128)
    drop = np.array([md.marginal and not md.controllable for md in modes], dtype=bool)
    for i in np.flatnonzero(drop & (eigs.imag != 0.0)):
        drop[np.argmin(np.abs(eigs - np.conj(eigs[i])))] = True

    def leading(re: float, im: float) -> bool:
        return bool(drop[np.argmin(np.abs(eigs - complex(re, im)))])

    try:
        S, Z, sdim = scipy_linalg.schur(A, output="real", sort=leading)
    except np.linalg.LinAlgError as exc:
        raise ModelError(f"cannot separate the uncontrollable modes by an ordered Schur form "
                         f"({exc})") from exc
    if sdim != int(drop.sum()):
        raise ModelError(f"cannot separate the uncontrollable modes: the ordered Schur form put "
                         f"{sdim} eigenvalues first, expected the {int(drop.sum())} excluded")
    return S, Z, drop


def design_arrays(result: DesignResult, Q_physical: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """What the controllers read of a design (the ``design/lqr.npz`` keys of the controller registry).

    ``K`` (4, n), ``K_lifted`` (4, p), ``T`` (n, p), ``A_design``, ``B_design``, ``Q``, ``P`` (n, n),
    ``R`` (4, 4) and ``Q_physical`` (12, 12), the weight on the physical error state.
    """
    return {"K": result.K, "K_lifted": result.lifted_gain, "Q_physical": np.asarray(Q_physical, dtype=np.float64),
            "P": result.P, "T": result.T, "A_design": result.A_design, "B_design": result.B_design,
            "Q": result.Q, "R": result.R}


def design_lqr(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    Q_phys: ArrayLike,
    R: ArrayLike,
    constant_column: int | None,
    tol: float = 1e-9,
    *,
    q_ref: ArrayLike | None = None,
    names: Sequence[str] | None = None,
    uncontrollable: str = "error",
) -> DesignResult:
    """LQR for the lifted model with the physical weight carried onto the lifted state.

    Steps: validate; :func:`deviation_model` ``(A_d, B_d, T_d)``;
    ``Q_d = T_d G^T Q_phys G T_d^T`` with ``G`` from :func:`physical_state_map`; PBH test of
    ``(A_d, B_d)`` (stabilisable?) and of ``(A_d, Q_phys^(1/2) G T_d^T)`` (detectable through
    the weight? this implies detectability of ``(A_d, C T_d^T)``, since ``G``'s rows lie in
    ``C``'s row space); then :func:`dlqr`.

    Exclusion (``uncontrollable="exclude"``). Let ``s`` marginal/unstable modes fail the
    controllability test (same test and ``tol``). The ordered real Schur form
    ``A_d = [Z1 Z2] [[T11, T12], [0, T22]] [Z1 Z2]^T`` with exactly those eigenvalues in
    ``T11`` (s, s) gives, in ``xi = Z^T e``, ``xi2+ = T22 xi2 + Z2^T B_d du``, independent of
    ``xi1``: ``span(Z1)`` is invariant and holds all the uncontrollability, so nothing is lost
    by designing on ``(T22, Z2^T B_d, Z2^T Q_d Z2, R)`` and applying ``du = -K Z2^T e``. The
    closed loop ``A_d - B_d K Z2^T`` is block upper triangular in ``xi``: its spectrum is
    ``eig(T22 - Z2^T B_d K)`` and the excluded ``eig(T11)``, which no gain can move. The cost
    the gain minimises ignores the weight on ``xi1`` (constant under the law, since ``xi1``
    evolves on its own). Detectability is tested on the design model; with no failing mode
    the result equals that of ``"error"``.

    Parameters
    ----------
    A : (p, p) array_like
        Identified lifted state matrix (one sample period).
    B : (p, m) array_like
        Identified input matrix (per N of thrust).
    C : (13, p) array_like
        State selection ``x = C z``.
    Q_phys : (12, 12) array_like
        Weight on ``[dp (m), dv (m/s), dtheta (rad), domega (rad/s)]``; the paper: ``1e3 I``.
    R : (m, m) array_like
        Input weight (1/N^2); the paper: ``I_4``.
    constant_column : int or None
        Index of the constant observable in ``z`` (removed, see :func:`deviation_model`).
    tol : float
        PBH margin below which a marginal/unstable mode counts as uncontrollable/unobservable.
    q_ref : (4,) array_like, optional
        Reference attitude for the attitude weight (default identity: hover, yaw 0).
    names : sequence of p str, optional
        Lifted coordinate names, for the report and error messages.
    uncontrollable : {"error", "exclude"}
        Marginal/unstable modes that fail the controllability test: ``"error"`` raises,
        ``"exclude"`` designs on the stabilisable part (see above).

    Returns
    -------
    DesignResult

    Raises
    ------
    ConfigError
        ``Q`` / ``R`` not symmetric PSD / PD, ``tol`` not > 0, ``uncontrollable`` unknown.
    ModelError
        "model is not stabilisable: modes lambda=... (|lambda|=..., PBH margin ...)" (policy
        ``"error"``); "model is not detectable through the state weight Q: modes ..." (with
        exclusion: "stabilisable part of the model is not detectable ..."); the excluded
        modes cannot be split off; or the DARE fails.
    """
    if uncontrollable not in UNCONTROLLABLE_POLICIES:
        raise ConfigError("uncontrollable", f"unknown value {uncontrollable!r}; valid: "
                          + ", ".join(UNCONTROLLABLE_POLICIES))
    tol = _check_tol(tol)
    A, B = _model(A, B)
    C = _matrix("C", C)
    p = A.shape[0]
    _check_shape("C", C, (STATE_DIM, p))
    Qp = check_weight("Q", Q_phys, (PHYSICAL_DIM, PHYSICAL_DIM), definite=False)
    Rm = check_weight("R", R, (B.shape[1], B.shape[1]), definite=True)
    if names is not None and len(names) != p:
        raise ValueError(f"names: expected {p} names, got {len(names)}")

    A_d, B_d, T = deviation_model(A, B, constant_column)
    G = physical_state_map(C, q_ref) @ T.T
    Q_d = lifted_state_weight(Qp, G)
    weight_factor = _psd_sqrt_factor(Qp) @ G
    design_names = None if names is None else [names[i] for i in np.flatnonzero(T.any(axis=0))]

    all_modes = pbh_report(A_d, B_d, weight_factor, tol=tol, unstable_only=False)
    weight_modes = [md for md in all_modes if md.marginal]
    bad = [md for md in weight_modes if not md.controllable]
    if bad and uncontrollable == "error":
        raise ModelError("model is not stabilisable: modes "
                         + "; ".join(md.describe("controllability", design_names) for md in bad))

    if bad:
        S, Z, drop = _schur_split(A_d, all_modes)
        excluded = [md for md, d in zip(all_modes, drop) if d]
        s = len(excluded)
        Z2 = Z[:, s:]
        A_r, B_r = S[s:, s:], Z2.T @ B_d
        Q_r = Z2.T @ Q_d @ Z2
        Q_r = 0.5 * (Q_r + Q_r.T)
        T_r = Z2.T @ T
        eig_excluded = np.linalg.eigvals(S[:s, :s]).astype(np.complex128)
        # Schur coordinates mix the lifted ones, so the design model's modes go unnamed.
        subject, r_names = "stabilisable part of the model", None
        design_modes = pbh_report(A_r, B_r, weight_factor @ Z2, tol=tol, unstable_only=True)
        left = [md for md in design_modes if not md.controllable]
        if left:
            raise ModelError("cannot separate the uncontrollable modes: the stabilisable part "
                             "still has uncontrollable modes "
                             + "; ".join(md.describe("controllability") for md in left))
    else:
        excluded = []
        A_r, B_r, Q_r, T_r = A_d, B_d, Q_d, T
        eig_excluded = np.zeros(0, dtype=np.complex128)
        subject, r_names = "model", design_names
        design_modes = weight_modes
    bad = [md for md in design_modes if not md.observable]
    if bad:
        raise ModelError(f"{subject} is not detectable through the state weight Q: modes "
                         + "; ".join(md.describe("observability", r_names) for md in bad))

    lqr = dlqr(A_r, B_r, Q_r, Rm)
    eig_open = np.linalg.eigvals(A).astype(np.complex128)
    eig_closed = np.concatenate([lqr.closed_loop_eigenvalues, eig_excluded])
    radius_open = float(np.max(np.abs(eig_open)))
    radius_closed = float(np.max(np.abs(eig_closed)))

    report = controllability_report(A_d, B_d, C @ T.T, tol, names=design_names)
    report["marginal_modes_through_weight"] = [md.to_dict(design_names) for md in weight_modes]
    report["design_marginal_modes_through_weight"] = [md.to_dict(r_names) for md in design_modes]
    report["uncontrollable"] = uncontrollable
    report["excluded_modes"] = [
        {**md.to_dict(design_names),
         "description": md.describe("controllability", design_names)}
        for md in excluded
    ]
    report["constant_column"] = None if constant_column is None else int(constant_column)
    if constant_column is not None:
        c = int(constant_column)
        row = A[c].copy()
        row[c] -= 1.0
        # How far the identified model is from the constant's known dynamics z_c+ = z_c.
        report["constant_row_residual"] = float(max(np.max(np.abs(row)),
                                                    np.max(np.abs(B[c]))))
    report.update({
        "lifted_dim": p,
        "deviation_dim": int(A_d.shape[0]),
        "design_dim": int(A_r.shape[0]),
        "spectral_radius_open": radius_open,
        "spectral_radius_closed": radius_closed,
        "dare_residual": lqr.dare_residual,
    })
    return DesignResult(
        K=lqr.K, P=lqr.P, A_design=A_r, B_design=B_r, Q=Q_r, R=Rm, T=T_r,
        eig_open=eig_open, eig_closed=eig_closed,
        spectral_radius_open=radius_open, spectral_radius_closed=radius_closed,
        dare_residual=lqr.dare_residual, report=report,
    )
