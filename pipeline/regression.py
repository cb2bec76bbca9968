"""Koopman operator regression with control: K = [A B] such that Z+ ~ A Z + B U.

The paper's EDMDc (eqs. dmdc/edmdc, Algorithm 1) in row-snapshot form: with lifted snapshots
``z`` (M, p), their successors ``z_next`` (M, p) and inputs ``u`` (M, m), the regressor is
``Omega^T = [z, u]`` (M, q), q = p + m, and the model is ``z_next ~ Omega^T K^T``.

All methods see the data only through a small factor of the augmented data
``D = [z, u, z_next]`` (M, n), n = q + p: an (n, n) matrix ``R`` with ``R^T R = D^T D``, built by
streaming over chunks of snapshots, so memory beyond the data is O(n^2) plus one chunk.
``accumulate="refined"`` (default) sums the Gram of ``[z, u, z_next - z]`` (successors lie
within O(dt) of their predecessors, so the differences carry their own scale; the factor of D
follows exactly) and then, in a second pass, recomputes the part of it that the sum cannot
resolve (its eigenpairs below 1e-4 of the largest, preconditioned as in shifted CholeskyQR2):
singular values come out about as accurate as from QR (to ~1e-14 of the largest) at the cost of
one Gram plus a product with the ill-resolved directions.
Columns equal bit for bit (checked) are factored once, and on the CPU the passes split the
snapshots over ``torch.get_num_threads()`` threads (bitwise reproducible per thread count).
``accumulate="qr"`` keeps the R factor of a streaming Householder QR (backward stable, about
four times slower). ``accumulate="gram"`` stops after the sum and squares the condition number,
so singular values below about ``sqrt(2 q eps)`` (1.3e-7 for q = 39) of the largest are
unresolvable and are truncated.

Columns are scaled to unit 2-norm after accumulation (``R S`` is exactly the factor of ``D S``),
which makes ``rtol``, ``alpha`` and the TLS step independent of the observables' units. All
reported singular values are those of this column-scaled ``Omega^T``.

The methods are the entries of :data:`IDENTIFICATION_METHODS`, each a :data:`Solver` on that
factor. Adding one takes a module that registers its solver and one YAML option
(``conf/identify/<method>.yaml``: ``method``, ``module``, and the method's own parameters under
``options``, which the solver reads from ``params.options``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
import math
import numbers
import re
from typing import Any

import numpy as np

from pipeline.errors import ConfigError, DataError
from pipeline.lazy import lazy_import
from pipeline.registry import Registry

torch = lazy_import("torch")

ACCUMULATORS: tuple[str, ...] = ("gram", "qr", "refined")

_EPS = float(np.finfo(np.float64).eps)
# Beyond this V22 is numerically singular: the scaled TLS solution has norm sqrt(1 - s^2) / s,
# s = sigma_min(V22) >= 1 / cond(V22), so K would be dominated by rounding in the last singular
# vectors.
_TLS_MAX_V22_COND = 1e8
# FISTA evaluates its duality gap every this many iterations; each check costs about one step.
_GAP_EVERY = 10
_POLISH_EVERY = 100
# The refined factor recomputes the Gram's eigenpairs below this fraction of its largest
# eigenvalue (singular values below 1e-2 of the largest); the rest are accurate to
# eps / (2 sqrt(_REFINE_BELOW)) = 50 eps of the largest singular value.
_REFINE_BELOW = 1e-4
# Rows per block of the Gram routes' products on the CPU (a block and its products fit in cache).
_CPU_BLOCK_ROWS = 8192
# Fewer rows than this per thread are summed on one thread (starting threads costs more).
_MIN_ROWS_PER_THREAD = 4 * _CPU_BLOCK_ROWS
# Columns whose Gram entries agree to this (cosine 1, equal norms) are checked for being equal
# bit for bit and, if they are, factored once.
_EQUAL_TOL = 1e-12
# Columns whose scaled inner product is this close to +-1 are reported as duplicates.
_DUPLICATE_TOL = 1e-9


@dataclass(frozen=True)
class FitParams:
    """Parameters of :func:`fit`; field names are the ``identify.*`` config keys.

    Attributes
    ----------
    method
        ``"ls"`` (EDMDc, pseudo-inverse by SVD), ``"tls"`` (total least squares on the numerical
        row space of Omega) or ``"l1"`` (L1-regularised least squares by FISTA).
    rtol
        Relative singular-value cut-off defining the numerical rank of the column-scaled Omega,
        in [0, 1). Raised to at least ``q eps`` (``accumulate="qr"``), ``max(q, 100) eps``
        (``"refined"``) or ``sqrt(2 q eps)`` (``"gram"``): below that the factor holds only
        rounding.
    rank
        Fixed rank of Omega's truncated SVD instead of ``rtol`` (ls, tls; l1's warm start);
        ``None`` uses rtol, and tls may then lower it to a well-posed rank.
    alpha
        L1 weight (> 0) on the column-scaled coefficients for ``method="l1"``; dimensionless,
        ``alpha >= 1`` always gives K = 0.
    max_iter
        FISTA iteration limit (>= 1).
    tol
        FISTA stop (> 0): lasso duality gap ``<= tol ||Z+ S||_F^2`` (= tol p for unit columns).
    chunk_size
        Snapshots per streamed chunk (>= 1).
    device
        ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    accumulate
        ``"refined"`` (default: Gram plus a refinement pass, as accurate as QR), ``"qr"``
        (streaming Householder QR) or ``"gram"`` (fastest, squares the condition number).
    options
        Parameters of a method registered outside this module (``identify.options``); the
        built-in methods take none.
    """

    method: str = "ls"
    rtol: float = 1e-10
    rank: int | None = None
    alpha: float = 1e-3
    max_iter: int = 5000
    tol: float = 1e-10
    chunk_size: int = 100_000
    device: str = "cpu"
    accumulate: str = "refined"
    options: Mapping[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise :class:`ConfigError` keyed by the first invalid field's name."""
        IDENTIFICATION_METHODS.get_entry(self.method, "method")
        if self.accumulate not in ACCUMULATORS:
            raise ConfigError(
                "accumulate", f"unknown accumulator {self.accumulate!r}; valid: {', '.join(ACCUMULATORS)}"
            )
        _check_real("rtol", self.rtol, low=0.0, high=1.0, low_open=False, high_open=True)
        if self.rank is not None:
            _check_int("rank", self.rank, 1)
        _check_real("alpha", self.alpha, low=0.0, low_open=True)
        _check_int("max_iter", self.max_iter, 1)
        _check_real("tol", self.tol, low=0.0, low_open=True)
        _check_int("chunk_size", self.chunk_size, 1)
        _check_device(self.device)


@dataclass
class FitResult:
    """An identified lifted model ``z+ = A z + B u`` and its diagnostics.

    Attributes
    ----------
    A
        (p, p) lifted state matrix.
    B
        (p, m) lifted input matrix, in lifted units per input unit (N for thrusts).
    method
        The method that produced it.
    singular_values
        (q,) singular values of the column-scaled (unit 2-norm columns) ``Omega^T = [z, u]``,
        descending.
    condition_number
        ``singular_values[0] / singular_values[-1]`` (inf when the smallest is 0).
    rank
        Rank of the truncated SVD of the column-scaled Omega that the solve used
        (``info["rank_numerical"]`` is the rank by ``rtol``).
    residual_rms
        (p,) root-mean-square one-step residual ``z_next - z A^T - u B^T`` on the training data,
        per lifted coordinate, in that coordinate's units.
    info
        JSON-ready extras: column RMS scales, rank details, ``warnings`` (list of str),
        ``dependent`` (duplicated/dependent Omega columns), and ``tls`` or ``l1`` details.
    """

    A: np.ndarray
    B: np.ndarray
    method: str
    singular_values: np.ndarray
    condition_number: float
    rank: int
    residual_rms: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def fit(
    z: np.ndarray,
    z_next: np.ndarray,
    u: np.ndarray,
    method: str = "ls",
    *,
    rtol: float = 1e-10,
    rank: int | None = None,
    alpha: float = 1e-3,
    max_iter: int = 5000,
    tol: float = 1e-10,
    chunk_size: int = 100_000,
    device: str = "cpu",
    accumulate: str = "refined",
    options: Mapping[str, Any] | None = None,
    traj: np.ndarray | None = None,
    step: np.ndarray | None = None,
) -> FitResult:
    """Identify ``A`` (p, p) and ``B`` (p, m) with ``z_next ~ z A^T + u B^T``.

    Parameters
    ----------
    z
        (M, p) lifted states, one snapshot per row (units of each observable).
    z_next
        (M, p) lifted successor states, ``z_next[k]`` one step after ``z[k]``.
    u
        (M, m) inputs applied between ``z[k]`` and ``z_next[k]`` (N for motor thrusts).
    method, rtol, rank, alpha, max_iter, tol, chunk_size, device, accumulate, options
        See :class:`FitParams`.
    traj, step
        Optional (M,) flight index and step index of every snapshot, used only to name the
        offending snapshot in data errors (``"flight 3 step 120"``).

    Returns
    -------
    FitResult
        float64 NumPy matrices and diagnostics; bitwise reproducible on CPU for the same input
        and thread count.

    Raises
    ------
    ConfigError
        An invalid parameter, keyed by its name.
    DataError
        Mismatched shapes, a non-finite value (naming the first offending snapshot), fewer
        snapshots than regressors (M < q, Assumption 2), or a singular TLS problem.
    """
    params = FitParams(method, rtol, rank, alpha, max_iter, tol, chunk_size, device, accumulate, dict(options or {}))
    params.validate()
    z, z_next, u = _check_data(z, z_next, u, traj, step)
    n_snap, p = z.shape
    m = u.shape[1]
    q = p + m
    if n_snap < q:
        raise DataError(
            f"too few snapshots: M = {n_snap} < q = p + m = {q} regressors (Assumption 2 needs M >= q)"
        )
    if params.rank is not None and params.rank > q:
        raise ConfigError("rank", f"must be <= q = p + m = {q}, got {params.rank}")

    dev = torch.device(params.device)
    scaled, scale = _factor(z, u, z_next, params, dev, traj, step)
    x_f, y_f = scaled[:, :q], scaled[:, q:]
    warnings: list[str] = []
    with _one_thread(dev):
        # (n, n) factors: BLAS threads only wait for each other on matrices this small (FISTA's
        # thousands of steps took seconds when other processes held the cores, and one eigh or
        # SVD of the factor 40 ms instead of 1 ms).
        left, sv, right_h = torch.linalg.svd(x_f, full_matrices=False)
        numerical, r, rtol_eff = _numerical_rank(sv, params, warnings)
        dependent = _dependent_columns(x_f, right_h[numerical:].T, p, numerical, q, rtol_eff, warnings)
        solve = IDENTIFICATION_METHODS[params.method]
        theta, r, extra = solve(x_f, y_f, left, sv, right_h, r, params, warnings)
        resid = torch.linalg.norm(y_f - x_f @ theta, dim=0)
    k_mat = (theta * scale[q:] / scale[:q, None]).T.cpu().numpy()

    sv_np = sv.cpu().numpy()
    rms = scale.cpu().numpy() / math.sqrt(n_snap)
    info: dict[str, Any] = {
        "method": params.method,
        "accumulate": params.accumulate,
        "device": params.device,
        "n_snapshots": n_snap,
        "n_chunks": -(-n_snap // params.chunk_size),
        "p": p,
        "m": m,
        "rtol": params.rtol,
        "rtol_effective": rtol_eff,
        "rank_requested": params.rank,
        "rank_numerical": numerical,
        "condition_number_truncated": float(sv_np[0] / sv_np[r - 1]),
        "scale_z_rms": rms[:p].tolist(),
        "scale_u_rms": rms[p:q].tolist(),
        "scale_z_next_rms": rms[q:].tolist(),
        "dependent": dependent,
        "warnings": warnings,
        **extra,
    }
    return FitResult(
        A=k_mat[:, :p].copy(),
        B=k_mat[:, p:].copy(),
        method=params.method,
        singular_values=sv_np,
        condition_number=float(sv_np[0] / sv_np[-1]) if sv_np[-1] > 0 else math.inf,
        rank=r,
        residual_rms=(resid * scale[q:]).cpu().numpy() / math.sqrt(n_snap),
        info=info,
    )


def _check_real(
    key: str,
    value: object,
    *,
    low: float,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(key, f"must be a finite number, got {value!r}")
    if value < low or (low_open and value == low):
        raise ConfigError(key, f"must be {'>' if low_open else '>='} {low:g}, got {value!r}")
    if value > high or (high_open and value == high):
        raise ConfigError(key, f"must be {'<' if high_open else '<='} {high:g}, got {value!r}")


def _check_int(key: str, value: object, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(key, f"must be an integer, got {value!r}")
    if value < low:
        raise ConfigError(key, f"must be >= {low}, got {value}")


def _check_device(device: object) -> None:
    if not isinstance(device, str) or not re.fullmatch(r"cpu|cuda(:\d+)?", device):
        raise ConfigError("device", f"unknown device {device!r}; valid: cpu, cuda, cuda:N")
    if device.startswith("cuda"):
        if torch.version.cuda is None:
            raise ConfigError(
                "device",
                f"CUDA requested but the installed torch {torch.__version__} is a CPU-only build; "
                f"install the CUDA build of the same version into .venv (`.venv/bin/pip install "
                f"torch=={torch.__version__.split('+')[0]} --index-url https://download.pytorch.org/whl/cu126`) "
                "or use device=cpu",
            )
        if not torch.cuda.is_available():
            raise ConfigError("device", "CUDA requested but torch.cuda.is_available() is False (no usable GPU)")
        index = int(device[5:]) if ":" in device else 0
        if index >= torch.cuda.device_count():
            raise ConfigError("device", f"{device} requested but only {torch.cuda.device_count()} CUDA devices")


def _check_data(
    z: np.ndarray,
    z_next: np.ndarray,
    u: np.ndarray,
    traj: np.ndarray | None,
    step: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrays = {"z": np.asarray(z), "z_next": np.asarray(z_next), "u": np.asarray(u)}
    for name, arr in arrays.items():
        if arr.ndim != 2:
            raise DataError(f"{name} must be 2-D (snapshots x columns), got shape {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise DataError(f"{name} must be real numeric, got dtype {arr.dtype}")
    z, z_next, u = arrays["z"], arrays["z_next"], arrays["u"]
    if z_next.shape != z.shape:
        raise DataError(f"z_next has shape {z_next.shape} but z has {z.shape}")
    if u.shape[0] != z.shape[0]:
        raise DataError(f"u has {u.shape[0]} snapshots but z has {z.shape[0]}")
    if z.shape[1] == 0 or u.shape[1] == 0:
        raise DataError(f"need p >= 1 lifted states and m >= 1 inputs, got p = {z.shape[1]}, m = {u.shape[1]}")
    if (traj is None) != (step is None):
        raise DataError("traj and step must be given together")
    for name, idx in (("traj", traj), ("step", step)):
        if idx is not None and np.shape(idx) != (z.shape[0],):
            raise DataError(f"{name} must have shape ({z.shape[0]},), got {np.shape(idx)}")
    return z, z_next, u


def _factor(
    z: np.ndarray,
    u: np.ndarray,
    z_next: np.ndarray,
    params: FitParams,
    dev: torch.device,
    traj: np.ndarray | None,
    step: np.ndarray | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Factor ``F`` (n, n) with ``F^T F = S D^T D S`` (unit-norm columns) and the norms ``1/S``."""
    p, q = z.shape[1], z.shape[1] + u.shape[1]
    if params.accumulate == "qr":
        return _scaled_factor(_accumulate(z, u, z_next, params, dev, traj, step), True, p, q)
    # The refined route factors D' = [z, u, z_next - z] = D T (T unit triangular, exact integers):
    # successors differ from their predecessors by O(dt), so in D the columns of z_next lie
    # within ~dt of those of z and the fit's residual adds a further small direction per
    # column; in D' those directions have their own scale and most need no second pass.
    difference = params.accumulate == "refined"
    gram = _accumulate(z, u, z_next, params, dev, traj, step, difference)
    if not bool(torch.isfinite(gram.diagonal()).all()):
        # A NaN or inf in the data reaches the diagonal of the Gram, so the data are scanned for
        # one only when that happens (the error names the first such snapshot); a finite
        # overflow is reported by _scaled_factor.
        _find_non_finite(z, u, z_next, params.chunk_size, traj, step)
    if params.accumulate == "gram":
        return _scaled_factor(gram, False, p, q)
    factor, norms = _refined_factor(z, u, z_next, gram, params, dev, p, q)
    return _undifference(factor, norms, p, q)


def _undifference(factor: torch.Tensor, norms: torch.Tensor, p: int, q: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The unit-column factor of ``D`` and its norms from those of ``D' = [z, u, z_next - z]``.

    ``D = D' T^-1`` adds each column of z back onto its difference: one rounding per entry of
    the factor, so the factor stays backward stable column by column (``||z_j|| ~ ||z_next_j||``).
    """
    unscaled = factor * norms
    unscaled[:, q:] += unscaled[:, :p]
    new_norms = _column_norms(torch.linalg.norm(unscaled, dim=0), p, q)
    return unscaled / new_norms, new_norms


def _stage_chunks(
    z: np.ndarray, u: np.ndarray, z_next: np.ndarray, chunk_size: int, extra_rows: int = 0
) -> Iterator[tuple[int, np.ndarray]]:
    """``(start, rows)`` with ``rows = [z, u, z_next][start:start + len(rows)]`` copied into one
    reused host buffer, so the augmented data are never materialised whole."""
    n_snap, p = z.shape
    q = p + u.shape[1]
    chunk = min(chunk_size, n_snap)
    stage = np.empty((extra_rows + chunk, q + p))
    for start in range(0, n_snap, chunk):
        stop = min(start + chunk, n_snap)
        rows = stage[extra_rows : extra_rows + stop - start]
        rows[:, :p] = z[start:stop]
        rows[:, p:q] = u[start:stop]
        rows[:, q:] = z_next[start:stop]
        yield start, rows


def _find_non_finite(
    z: np.ndarray,
    u: np.ndarray,
    z_next: np.ndarray,
    chunk_size: int,
    traj: np.ndarray | None,
    step: np.ndarray | None,
) -> None:
    p, q = z.shape[1], z.shape[1] + u.shape[1]
    for start, rows in _stage_chunks(z, u, z_next, chunk_size):
        _check_finite(rows, start, p, q, traj, step)


def _accumulate(
    z: np.ndarray,
    u: np.ndarray,
    z_next: np.ndarray,
    params: FitParams,
    dev: torch.device,
    traj: np.ndarray | None,
    step: np.ndarray | None,
    difference: bool = False,
) -> torch.Tensor:
    """``D^T D`` or the R factor of ``D = [z, u, z_next]`` (n, n), one chunk at a time; with
    ``difference`` the Gram of ``[z, u, z_next - z]``."""
    p, q = z.shape[1], z.shape[1] + u.shape[1]
    n = q + p
    if params.accumulate != "qr":
        # Block products of the three arrays' rows, read in place: assembling D costs as much as
        # the products. The Gram routes check finiteness once, on the result.
        spans = ((0, p), (p, q), (q, n))

        def add_block(accs: list[torch.Tensor], parts: tuple[torch.Tensor, ...], scratch: _Scratch) -> None:
            acc = accs[0]
            for i, (a0, a1) in enumerate(spans):
                for j in range(i, 3):
                    b0, b1 = spans[j]
                    acc[a0:a1, b0:b1].addmm_(parts[i].T, parts[j])

        (acc,) = _sum_over_rows(z, u, z_next, params.chunk_size, dev, [(n, n)], add_block, difference)
        return torch.triu(acc) + torch.triu(acc, 1).T
    acc = torch.zeros((n, n), dtype=torch.float64, device=dev)
    # The buffer's first n rows carry the running R, so that [R; chunk] is factorised in place
    # of a concatenated copy.
    for start, rows in _stage_chunks(z, u, z_next, params.chunk_size, extra_rows=n):
        _check_finite(rows, start, p, q, traj, step)
        stage_t = torch.from_numpy(rows.base)[: n + len(rows)]  # [running R; chunk]
        stage_t[:n].copy_(acc)
        acc = torch.linalg.qr(stage_t.to(dev), mode="r").R
    return acc


class _Scratch:
    """Per-thread reusable buffers: allocating a fresh block-sized tensor per block costs as much
    as the arithmetic on it (the memory is touched anew every time)."""

    def __init__(self, dev: torch.device) -> None:
        self._dev = dev
        self._buffers: dict[str, torch.Tensor] = {}

    def get(self, name: str, rows: int, cols: int) -> torch.Tensor:
        buf = self._buffers.get(name)
        if buf is None or buf.shape[0] < rows or buf.shape[1] != cols:
            buf = torch.empty((rows, cols), dtype=torch.float64, device=self._dev)
            self._buffers[name] = buf
        return buf[:rows]


def _row_chunks(
    arrays: list[torch.Tensor],
    start: int,
    stop: int,
    chunk_size: int,
    dev: torch.device,
    difference: bool,
    scratch: _Scratch,
) -> Iterator[tuple[torch.Tensor, ...]]:
    """Consecutive row blocks ``[start, stop)`` of ``(z, u, z_next)``, on ``dev``; with
    ``difference`` the last is ``z_next - z`` (each entry rounded once, or exact when the two
    are within a factor of two).

    On the CPU the blocks are at most ``_CPU_BLOCK_ROWS`` long, whatever ``chunk_size``: the
    products of a block and its results then stay in cache (about a third faster at p = 35).
    """
    step = chunk_size if dev.type != "cpu" else min(chunk_size, _CPU_BLOCK_ROWS)
    for begin in range(start, stop, step):
        end = min(begin + step, stop)
        z_b, u_b, zn_b = (a[begin:end].to(dev) for a in arrays)
        if difference:
            zn_b = torch.sub(zn_b, z_b, out=scratch.get("difference", *zn_b.shape))
        yield z_b, u_b, zn_b


def _sum_over_rows(
    z: np.ndarray,
    u: np.ndarray,
    z_next: np.ndarray,
    chunk_size: int,
    dev: torch.device,
    shapes: list[tuple[int, int]],
    add_block: Callable[[list[torch.Tensor], tuple[torch.Tensor, ...], _Scratch], None],
    difference: bool = False,
) -> list[torch.Tensor]:
    """``sum_b f(block_b)`` over the row blocks of ``(z, u, z_next)`` (``z_next - z`` with
    ``difference``), accumulated by ``add_block(accs, (z_b, u_b, z_next_b))`` into float64
    tensors of ``shapes``; ``scratch`` holds the calling thread's buffers.

    On the CPU the rows are split into ``torch.get_num_threads()`` contiguous ranges (one below
    ``2 * _MIN_ROWS_PER_THREAD`` rows), one per Python thread with one BLAS thread each, summed
    in range order: products of a few dozen columns are too small for the BLAS to spread over
    cores (two threads ran no faster than one, and far slower when other processes hold the
    cores and the BLAS threads wait for each other), but whole ranges are not. The split depends only on the row count and the thread
    count, so the result is bitwise the same for the same input and thread count.
    """
    arrays = [torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)) for a in (z, u, z_next)]
    n_rows = len(z)
    workers = torch.get_num_threads() if dev.type == "cpu" else 1
    workers = max(1, min(workers, n_rows // _MIN_ROWS_PER_THREAD))

    def partial(start: int, stop: int) -> list[torch.Tensor]:
        if workers > 1:
            # OpenMP's thread count is per thread: a new thread would start OMP_NUM_THREADS
            # of its own for every product.
            torch.set_num_threads(1)
        accs = [torch.zeros(shape, dtype=torch.float64, device=dev) for shape in shapes]
        scratch = _Scratch(dev)
        for parts in _row_chunks(arrays, start, stop, chunk_size, dev, difference, scratch):
            add_block(accs, parts, scratch)
        return accs

    bounds = [n_rows * i // workers for i in range(workers + 1)]
    with _one_thread(dev):
        if workers == 1:
            parts = [partial(0, n_rows)]
        else:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                parts = list(pool.map(partial, bounds[:-1], bounds[1:]))
    totals = parts[0]
    for extra in parts[1:]:
        for total, add in zip(totals, extra):
            total += add
    return totals


@contextmanager
def _one_thread(dev: torch.device) -> Iterator[None]:
    """Run torch's CPU work in this thread on one BLAS thread, restoring the count after."""
    threads = torch.get_num_threads()
    if dev.type == "cpu":
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if dev.type == "cpu":
            torch.set_num_threads(threads)


def _refined_factor(
    z: np.ndarray,
    u: np.ndarray,
    z_next: np.ndarray,
    gram: torch.Tensor,
    params: FitParams,
    dev: torch.device,
    p: int,
    q: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gram's factor with its ill-resolved subspace recomputed from the data.

    Here D stands for the differenced data ``[z, u, z_next - z]`` whose Gram ``gram`` is. The
    eigenvalues of the unit-diagonal Gram carry an absolute error of about ``eps ||G||``,
    so its eigenpairs below ``_REFINE_BELOW ||G||`` are unreliable and the rest are accurate.
    A second pass over the data forms ``W = D S V_k C`` for the k unreliable eigenvectors
    ``V_k``, with ``C = (lambda_k + shift)^(-1/2)`` scaling W to norm ~1 (the preconditioning of
    shifted CholeskyQR2, Fukaya et al. 2020, restricted to that subspace), and factors ``W^T W``,
    whose rounding error is now ~eps relative to 1 rather than to ``||G||``. The factor is
    ``[sqrt(Lambda_L) V_L^T; F_k C^-1 V_k^T]``. Dropping the Gram's coupling between the two
    subspaces (itself ~eps ||G||) moves a singular value by at most
    ``eps / sqrt(_REFINE_BELOW)`` of the largest, a hundred rounding units; the second pass costs
    ``2 M n k`` flops against the Gram's ``2 M n^2``, and nothing when the data are well
    conditioned (k = 0).

    Columns that the Gram shows as equal (the paper's lifting repeats ``p``, ``pdot`` and the
    constant) are factored once: ``D = D_u E`` with E copying columns, so the factor of D is
    exactly that of the distinct columns ``D_u`` with the copies' columns repeated, and each
    copy no longer adds an exactly-zero direction to refine. The second pass checks that they
    are equal bit for bit; if any is not, the factor is refined again without merging them.
    A column whose sum of squares is exactly 0 is zero (or below 1e-154 in every entry) and
    gets a zero column of the factor: the constant's difference is one.
    """
    scaled, norms = _scaled_gram(gram, p, q)
    n = q + p
    zero = (gram.diagonal() == 0).cpu().tolist()
    copy_of = _equal_column_candidates(scaled, norms)
    factor = _refine_distinct(z, u, z_next, scaled, norms, copy_of, zero, params, dev, p, q)
    if factor is None:
        factor = _refine_distinct(z, u, z_next, scaled, norms, list(range(n)), zero, params, dev, p, q)
        assert factor is not None
    else:
        # The copies' norms are those of their originals (equal data; the sums may round apart).
        norms = norms[torch.tensor(copy_of, device=dev)]
    return factor, norms


def _equal_column_candidates(scaled: torch.Tensor, norms: torch.Tensor) -> list[int]:
    """``copy_of[j]``: the first column that column j looks equal to by the Gram (j if none)."""
    n = scaled.shape[0]
    near = (scaled >= 1.0 - _EQUAL_TOL) & ((norms[:, None] - norms[None, :]).abs() <= _EQUAL_TOL * norms[:, None])
    near_np = near.cpu().numpy()
    copy_of = list(range(n))
    for j in range(n):
        for i in range(j):
            if copy_of[i] == i and near_np[i, j]:
                copy_of[j] = i
                break
    return copy_of


def _refine_distinct(
    z: np.ndarray,
    u: np.ndarray,
    z_next: np.ndarray,
    scaled: torch.Tensor,
    norms: torch.Tensor,
    copy_of: list[int],
    zero: list[bool],
    params: FitParams,
    dev: torch.device,
    p: int,
    q: int,
) -> torch.Tensor | None:
    """The refined factor (n, n) of the nonzero columns ``j == copy_of[j]`` of the differenced
    data, the copies copied from their originals and the ``zero`` ones zero; ``None`` if some
    copy is not bitwise equal to its original in the data."""
    n = q + p
    keep = [j for j in range(n) if copy_of[j] == j and not zero[j]]
    pairs = [(copy_of[j], j) for j in range(n) if copy_of[j] != j]
    keep_t = torch.tensor(keep, device=dev)
    with _one_thread(dev):
        evals, evecs = torch.linalg.eigh(scaled[keep_t][:, keep_t])
    top = float(evals[-1].item())
    k = int((evals < _REFINE_BELOW * top).sum().item())
    distinct = evals[k:].clamp(min=0.0).sqrt()[:, None] * evecs[:, k:].T
    if k or pairs:
        shift = n * _EPS * top
        inv_root = (evals[:k].clamp(min=0.0) + shift).rsqrt()
        project = torch.zeros((n, k), dtype=torch.float64, device=dev)
        project[keep_t] = (evecs[:, :k] * inv_root) / norms[keep_t, None]
        # One column at a time: a 1-D strided comparison costs half of a 2-D one over the same
        # entries.
        columns = [(_array_column(i, p, q), _array_column(j, p, q)) for i, j in pairs]

        def add_block(accs: list[torch.Tensor], parts: tuple[torch.Tensor, ...], scratch: _Scratch) -> None:
            small_gram, unequal = accs
            if k:
                z_c, u_c, zn_c = parts
                w = torch.mm(z_c, project[:p], out=scratch.get("w", len(z_c), k))
                w.addmm_(u_c, project[p:q]).addmm_(zn_c, project[q:])
                small_gram.addmm_(w.T, w)
            for (ai, ci), (aj, cj) in columns:
                if not torch.equal(parts[ai][:, ci], parts[aj][:, cj]):
                    unequal += 1

        small_gram, unequal = _sum_over_rows(
            z, u, z_next, params.chunk_size, dev, [(k, k), (1, 1)], add_block, difference=True
        )
        if bool(unequal.item() > 0):
            return None
        if k:
            with _one_thread(dev):
                mu, vecs = torch.linalg.eigh(small_gram)
            small = (mu.clamp(min=0.0).sqrt()[:, None] * vecs.T) / inv_root
            distinct = torch.cat([distinct, small @ evecs[:, :k].T])
    # A last, zero column stands for the zero columns of the data.
    distinct = torch.cat([distinct, torch.zeros((len(keep), 1), dtype=torch.float64, device=dev)], dim=1)
    position = {j: c for c, j in enumerate(keep)}
    source = [len(keep) if zero[copy_of[j]] else position[copy_of[j]] for j in range(n)]
    factor = torch.zeros((n, n), dtype=torch.float64, device=dev)
    factor[: len(keep)] = distinct[:, torch.tensor(source, device=dev)]
    return factor


def _array_column(col: int, p: int, q: int) -> tuple[int, int]:
    """Which of ``(z, u, z_next)`` column ``col`` of ``[z, u, z_next]`` lies in, and where."""
    return (0, col) if col < p else (1, col - p) if col < q else (2, col - q)


def _scaled_gram(gram: torch.Tensor, p: int, q: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The unit-diagonal Gram ``S G S`` and the column norms ``1/S``."""
    norms = _column_norms(gram.diagonal().sqrt(), p, q)
    return gram / norms / norms[:, None], norms


def _column_norms(norms: torch.Tensor, p: int, q: int) -> torch.Tensor:
    finite = torch.isfinite(norms)
    if not bool(finite.all()):
        name, j = _augmented_column(int(torch.argmin(finite.to(torch.int8)).item()), p, q)
        raise DataError(f"{name}[:, {j}] is too large for float64: its sum of squares overflows; rescale it")
    # An all-zero column keeps norm 1 so it stays exactly zero instead of becoming NaN.
    return torch.where(norms > 0, norms, torch.ones_like(norms))


def _scaled_factor(acc: torch.Tensor, is_qr: bool, p: int, q: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Factor ``F`` (n, n) with ``F^T F = S D^T D S`` for unit-norm columns, and the norms ``1/S``."""
    if is_qr:
        norms = _column_norms(torch.linalg.norm(acc, dim=0), p, q)
        return acc / norms, norms
    # Factor the unit-diagonal Gram: eigh's absolute error ~eps ||G|| would otherwise wipe out
    # columns that are orders of magnitude smaller than the largest.
    scaled, norms = _scaled_gram(acc, p, q)
    with _one_thread(acc.device):
        evals, evecs = torch.linalg.eigh(scaled)
    return evals.clamp(min=0.0).sqrt()[:, None] * evecs.T, norms


def _augmented_column(col: int, p: int, q: int) -> tuple[str, int]:
    """Array name and column index of column ``col`` of ``[z, u, z_next]``."""
    return ("z", col) if col < p else ("u", col - p) if col < q else ("z_next", col - q)


def _check_finite(
    rows: np.ndarray,
    start: int,
    p: int,
    q: int,
    traj: np.ndarray | None,
    step: np.ndarray | None,
) -> None:
    bad = ~np.isfinite(rows)
    if not bad.any():
        return
    i, col = np.argwhere(bad)[0]
    k = start + int(i)
    name, j = _augmented_column(int(col), p, q)
    where = f"flight {traj[k]} step {step[k]}" if traj is not None else f"snapshot {k}"
    raise DataError(f"non-finite value {rows[i, col]} in {name}[:, {j}] at {where}")


def _numerical_rank(sv: torch.Tensor, params: FitParams, warnings: list[str]) -> tuple[int, int, float]:
    """Numerical rank of the scaled Omega (by rtol), the rank the solve uses, and the cut-off."""
    if not bool(sv[0] > 0):
        raise DataError("Omega = [z, u] is all zeros: nothing to regress on")
    # Singular values below the rounding floor carry no information and inverting them yields
    # garbage; D^T D resolves them only down to ~sqrt(q eps) of the largest.
    q = sv.numel()
    floor = {"qr": q * _EPS, "refined": max(q, 1.0 / math.sqrt(_REFINE_BELOW)) * _EPS,
             "gram": math.sqrt(2 * q * _EPS)}[params.accumulate]
    rtol = max(params.rtol, floor)
    numerical = int((sv > rtol * sv[0]).sum().item())
    if params.rank is None:
        return numerical, numerical, rtol
    resolvable = int((sv > floor * sv[0]).sum().item())
    if params.rank > resolvable:
        warnings.append(
            f"rank {params.rank} requested but only {resolvable} singular values of Omega are "
            f"above the rounding floor ({floor:.1e} of the largest); using rank {resolvable}"
        )
        return numerical, resolvable, rtol
    return numerical, params.rank, rtol


def _dependent_columns(
    x_f: torch.Tensor,
    null: torch.Tensor,
    p: int,
    r: int,
    q: int,
    rtol: float,
    warnings: list[str],
) -> dict[str, Any]:
    """Name the duplicated columns and the columns spanning the rest of Omega's null space."""
    if r == q:
        return {"duplicates": [], "other": []}
    cos = (x_f.T @ x_f).cpu().numpy()  # x_f has unit-norm columns
    first: dict[int, int] = {}
    for i in range(q):
        for j in range(i + 1, q):
            if j not in first and i not in first and abs(abs(cos[i, j]) - 1.0) < _DUPLICATE_TOL:
                first[j] = i
    pairs = sorted((i, j) for j, i in first.items())
    null_np = null.cpu().numpy()
    if pairs:
        diffs = np.zeros((q, len(pairs)))
        for c, (i, j) in enumerate(pairs):
            diffs[i, c], diffs[j, c] = 1.0, -np.sign(cos[i, j])
        basis, _ = np.linalg.qr(diffs)
        null_np = null_np - basis @ (basis.T @ null_np)
    other: list[int] = []
    if null_np.size:
        u_rem, s_rem, _ = np.linalg.svd(null_np, full_matrices=False)
        rem = u_rem[:, s_rem > 0.5]
        other = [int(j) for j in np.flatnonzero(np.linalg.norm(rem, axis=1) > 0.05)]

    def name(j: int) -> str:
        return "{}[{}]".format(*_augmented_column(j, p, q))

    parts = [f"Omega = [z, u] is rank deficient: numerical rank {r} of q = {q} (rtol {rtol:.1e})"]
    if pairs:
        dup = ", ".join(f"{name(i)}={'-' if cos[i, j] < 0 else ''}{name(j)}" for i, j in pairs)
        parts.append(f"duplicated columns: {dup}")
    if other:
        parts.append("other dependent directions involve " + ", ".join(name(j) for j in other))
    warnings.append("; ".join(parts))
    return {"duplicates": [[int(i), int(j)] for i, j in pairs], "other": other}


# A string, so that defining the alias does not import torch.
Solver = Callable[
    ["torch.Tensor", "torch.Tensor", "torch.Tensor", "torch.Tensor", "torch.Tensor", int, FitParams, list[str]],
    "tuple[torch.Tensor, int, dict[str, Any]]",
]
"""An identification method: ``solve(x_f, y_f, left, sv, right_h, r, params, warnings)``.

``x_f`` (n, q) and ``y_f`` (n, p) are the column-scaled factor of ``[z, u]`` and ``z_next``
(``x_f^T x_f = S Omega Omega^T S``, unit 2-norm columns); ``left, sv, right_h`` the thin SVD of
``x_f``; ``r`` the numerical rank by ``rtol``; ``params`` the :class:`FitParams` (a registered
method reads its own parameters from ``params.options``); ``warnings`` a list to append to.
Returns ``theta`` (q, p) with ``y_f ~ x_f theta`` in the scaled coordinates, the rank used and a
JSON-ready dict merged into ``FitResult.info`` (by convention ``{method: details}``, or ``{}``).
"""
#: Identification method name -> :data:`Solver`.
IDENTIFICATION_METHODS: Registry[Solver] = Registry("method")


def _solve_ls(
    x_f: torch.Tensor,
    y_f: torch.Tensor,
    left: torch.Tensor,
    sv: torch.Tensor,
    right_h: torch.Tensor,
    r: int,
    params: FitParams,
    warnings: list[str],
) -> tuple[torch.Tensor, int, dict[str, Any]]:
    """Minimum-norm least squares in scaled coordinates by the rank-r truncated SVD."""
    theta = right_h[:r].T @ ((left[:, :r].T @ y_f) / sv[:r, None])
    return theta, r, {}


def _reduced_augmented(left: torch.Tensor, sv: torch.Tensor, y_f: torch.Tensor, r: int) -> torch.Tensor:
    """Factor of ``[Omega^T V_r, Z+]``; ``x_f V_r = U_r diag(s_r)`` exactly, without a product."""
    return torch.cat([left[:, :r] * sv[:r], y_f], dim=1)


def _solve_tls(
    x_f: torch.Tensor,
    y_f: torch.Tensor,
    left: torch.Tensor,
    sv: torch.Tensor,
    right_h: torch.Tensor,
    r: int,
    params: FitParams,
    warnings: list[str],
) -> tuple[torch.Tensor, int, dict[str, Any]]:
    """TLS on Omega's rank-r row space (Hemati et al. 2017): SVD of the reduced ``[X V_r, Y]``.

    The TLS problem has a unique, stable solution only if the smallest kept singular value of
    the reduced Omega exceeds the largest discarded one of the augmented matrix (Golub & Van
    Loan 1980). Lifted flight data violates this at its numerical rank (closure error acts as
    large "noise" while near-collinear observables give small singular values), and the TLS
    solution then moves into those directions and returns a wildly unstable A. With
    ``rank=None`` the rank is therefore lowered to the largest well-posed one (truncated TLS,
    Fierro et al. 1997); an explicit ``rank`` is kept and only warned about.
    """
    rank_rtol = r
    if params.rank is None:
        while r > 0 and not _tls_well_posed(left, sv, y_f, r):
            r -= 1
        if r == 0:
            raise DataError(
                f"TLS failed: no rank <= {rank_rtol} makes the TLS problem well posed "
                "(the residual exceeds every singular value of Omega); use method=ls"
            )
        if r < rank_rtol:
            warnings.append(
                f"tls: rank lowered from {rank_rtol} to {r}, the largest at which the TLS problem "
                f"is well posed (sigma_min(Omega V_r) > sigma_(r+1)([Omega V_r, Z+])); "
                "method=ls keeps the full rank"
            )
    _, sig, vh = torch.linalg.svd(_reduced_augmented(left, sv, y_f, r), full_matrices=False)
    tail = vh[r:].T
    v12, v22 = tail[:r], tail[r:]
    v22_sv = torch.linalg.svdvals(v22)
    v22_cond = float((v22_sv[0] / v22_sv[-1]).item()) if v22_sv[-1] > 0 else math.inf
    if not v22_cond <= _TLS_MAX_V22_COND:
        raise DataError(
            f"TLS failed: V22 is singular (cond {v22_cond:.1e}); lower identify.rank or use method=ls"
        )
    theta_red = -torch.linalg.solve(v22.T, v12.T).T
    sig_np = sig.cpu().numpy()
    gap = float(sig_np[r] / sv[r - 1].item())
    if gap >= 1.0:
        warnings.append(
            f"tls: the TLS problem at rank {r} is not well posed (sigma_(r+1) of the augmented "
            f"matrix is {gap:.2g} x the smallest kept singular value of Omega); the solution is "
            "sensitive to noise: lower identify.rank or use method=ls"
        )
    details = {
        "rank_rtol": rank_rtol,
        "v22_condition_number": v22_cond,
        "well_posedness_ratio": gap,
        "augmented_singular_values": sig_np.tolist(),
    }
    return right_h[:r].T @ theta_red, r, {"tls": details}


def _tls_well_posed(left: torch.Tensor, sv: torch.Tensor, y_f: torch.Tensor, r: int) -> bool:
    sig = torch.linalg.svdvals(_reduced_augmented(left, sv, y_f, r))
    return bool(sig[r] < sv[r - 1])


def _solve_l1(
    x_f: torch.Tensor,
    y_f: torch.Tensor,
    left: torch.Tensor,
    sv: torch.Tensor,
    right_h: torch.Tensor,
    r: int,
    params: FitParams,
    warnings: list[str],
) -> tuple[torch.Tensor, int, dict[str, Any]]:
    """``min 0.5 ||Y - X Theta||_F^2 + alpha ||Theta||_1`` by FISTA with adaptive restart.

    Warm-started, per output, at the least-squares solution or at zero; the gradient restart
    of O'Donoghue & Candes (2015) helps on the strongly convex part. Stops when the duality gap is below
    ``tol ||Y||_F^2`` (the criterion of scikit-learn's Lasso), which certifies the objective's
    accuracy rather than merely a small step. Collinear observables make FISTA slow to finish,
    so every ``_POLISH_EVERY`` iterations the KKT system on the current support and signs is
    solved exactly; it is the answer if its duality gap meets the tolerance, and FISTA restarts
    from it if its gap is at least below the iterate's (the polished point then fixes most of
    the support, and the few coordinates it gets wrong are corrected within ~100 steps).

    The iterations run in NumPy on the CPU whatever the device: on (q, p) matrices of a few
    dozen rows each of torch's operations costs several times its arithmetic.
    """
    x_np, y_np = x_f.cpu().numpy(), y_f.cpu().numpy()
    gram = x_np.T @ x_np
    cross = x_np.T @ y_np
    lipschitz = float(sv[0].item()) ** 2
    shrink = params.alpha / lipschitz
    target = params.tol * float(np.sum(y_np * y_np))
    theta = _solve_ls(x_f, y_f, left, sv, right_h, r, params, warnings)[0].cpu().numpy()
    # Per output, start from the least-squares solution or from zero, whichever is closer to
    # optimal: on ill-conditioned liftings the LS coefficients along weak directions can be so
    # large that their L1 norm dwarfs the data (duality gap 1e3 against ||Z+||^2 = 35 for the
    # paper experiment), and FISTA shrinks them at the pace of those weak directions.
    zero = np.zeros_like(theta)
    theta = np.where(_lasso_duality_gaps(x_np, y_np, zero, params.alpha)
                     < _lasso_duality_gaps(x_np, y_np, theta, params.alpha), zero, theta)
    polish = _SupportPolish(gram, cross, params.alpha)
    momentum = theta.copy()
    # The outputs are independent lassos: each column keeps its own momentum and restarts.
    t = np.ones(theta.shape[1])
    gap = math.inf
    iterations = restarts = 0
    polished = False
    gram_step, cross_step = gram / lipschitz, cross / lipschitz
    for iterations in range(1, params.max_iter + 1):
        grad_step = momentum - gram_step @ momentum + cross_step
        new = grad_step - np.clip(grad_step, -shrink, shrink)  # soft threshold
        delta = new - theta
        restart = np.einsum("ij,ij->j", momentum - new, delta) > 0.0
        t_next = np.where(restart, 1.0, 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t)))
        momentum = new + np.where(restart, 0.0, (t - 1.0) / t_next) * delta
        t = t_next
        theta = new
        if iterations % _GAP_EVERY == 0 or iterations == params.max_iter:
            gaps = _lasso_duality_gaps(x_np, y_np, theta, params.alpha)
            gap = float(gaps.sum())
            if gap <= target:
                break
            if iterations % _POLISH_EVERY == 0 or iterations == params.max_iter:
                candidate = polish(theta)
                candidate_gaps = _lasso_duality_gaps(x_np, y_np, candidate, params.alpha)
                if float(candidate_gaps.sum()) <= target:
                    theta, gap, polished = candidate, float(candidate_gaps.sum()), True
                    break
                if float(candidate_gaps.sum()) < gap:
                    theta, momentum, gap = candidate, candidate.copy(), float(candidate_gaps.sum())
                    t = np.ones_like(t)
                    restarts += 1
    converged = gap <= target
    if not converged:
        warnings.append(
            f"l1 did not converge in max_iter = {params.max_iter} iterations "
            f"(duality gap {gap:.1e} > tol * ||Z+||^2 = {target:.1e})"
        )
    nnz = int(np.count_nonzero(theta))
    details = {
        "alpha": params.alpha,
        "iterations": iterations,
        "converged": converged,
        "duality_gap": gap,
        "polished": polished,
        "restarts_from_polish": restarts,
        "nnz": nnz,
        "sparsity": 1.0 - nnz / theta.size,
    }
    return torch.from_numpy(theta).to(x_f.device), r, {"l1": details}


class _SupportPolish:
    """Per output, the solution of ``G_SS theta_S = H_S - alpha sign(theta_S)`` on the support S
    of theta; outputs whose signs did not change since the last call keep their solution (the
    solves were a third of FISTA's time)."""

    def __init__(self, gram: np.ndarray, cross: np.ndarray, alpha: float) -> None:
        self._gram, self._cross, self._alpha = gram, cross, alpha
        self._signs: np.ndarray | None = None
        self._polished = np.zeros_like(cross)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        signs = np.sign(theta)
        changed = range(theta.shape[1]) if self._signs is None else np.flatnonzero((signs != self._signs).any(axis=0))
        for i in changed:
            support = signs[:, i] != 0
            self._polished[:, i] = 0.0
            if support.any():
                # torch, on the caller's one BLAS thread: NumPy's LAPACK would spread a 39 x 39
                # eigendecomposition over its threads (15x slower on two loaded cores).
                g_ss = torch.from_numpy(self._gram[np.ix_(support, support)])
                rhs = self._cross[support, i] - self._alpha * signs[support, i]
                self._polished[support, i] = torch.linalg.pinv(g_ss, hermitian=True).numpy() @ rhs
        self._signs = signs
        return self._polished.copy()


def _lasso_duality_gaps(x_f: np.ndarray, y_f: np.ndarray, theta: np.ndarray, alpha: float) -> np.ndarray:
    """Per output (p,): primal minus the dual value of the residual rescaled into the dual
    feasible set."""
    resid = y_f - x_f @ theta
    corr_max = np.abs(x_f.T @ resid).max(axis=0)
    scale = np.minimum(alpha / np.maximum(corr_max, 1e-300), 1.0)
    rr = np.sum(resid * resid, axis=0)
    primal = 0.5 * rr + alpha * np.abs(theta).sum(axis=0)
    dual = scale * np.sum(y_f * resid, axis=0) - 0.5 * scale * scale * rr
    return primal - dual


IDENTIFICATION_METHODS.register("ls", _solve_ls)
IDENTIFICATION_METHODS.register("tls", _solve_tls)
IDENTIFICATION_METHODS.register("l1", _solve_l1)
