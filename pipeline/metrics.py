"""Error metrics per state group: the paper's NRMSE table (Table II) and tracking RMS.

Groups are those of :data:`pipeline.state.STATE_GROUPS`: position (m), velocity (m/s), Euler
angles roll/pitch/yaw (rad, ZYX, from the quaternion) and body angular velocity (rad/s).
Euler-angle *differences* are wrapped to [-pi, pi) before any norm, so a prediction at
yaw = pi - 0.01 against a truth at -pi + 0.01 is 0.02 rad off, not 2 pi - 0.02. (Near pitch =
+-90 deg roll and yaw are individually ill-defined; the metric inherits that from the paper.)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import DataError
from pipeline.rotation import quat_to_euler
from pipeline.state import ANGULAR_VELOCITY, POSITION, QUATERNION, STATE_DIM, STATE_GROUPS, VELOCITY

Array = NDArray[np.float64]

#: Name of the summary row that averages the group rows (the paper's "Mean").
MEAN_ROW = "mean"


def wrap_angle(angle: Any) -> Array:
    """Angles (any shape, rad) mapped to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


_SHAPES = {1: "(..., 13)", 2: "(..., T, 13)", 3: "(W, H, 13)"}


def _as_states(x: Any, what: str, min_ndim: int) -> Array:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < min_ndim or x.shape[-1] != STATE_DIM:
        raise DataError(f"{what}: expected states of shape {_SHAPES[min_ndim]}, got {x.shape}")
    return x


def _as_pair(a: Any, b: Any, what: str, min_ndim: int) -> tuple[Array, Array]:
    a, b = _as_states(a, what, min_ndim), _as_states(b, what, min_ndim)
    if a.shape != b.shape:
        raise DataError(f"{what}: shapes differ, {a.shape} vs {b.shape}")
    return a, b


def state_groups(x: Any, unwrap_yaw: bool = False) -> dict[str, Array]:
    """Split states into the paper's four groups.

    Parameters
    ----------
    x : array_like, shape (..., 13), or (..., T, 13) with ``unwrap_yaw``
        States (see :mod:`pipeline.state`).
    unwrap_yaw
        Unwrap yaw along the time axis (axis -2 of ``x``) so a trajectory crossing +-pi stays
        continuous; it starts from the principal value at the first step.

    Returns
    -------
    dict of str to ndarray, each shape (..., 3)
        ``position`` (m), ``velocity`` (m/s), ``euler`` (roll, pitch, yaw in rad, ZYX, via
        :func:`pipeline.rotation.quat_to_euler`), ``angular_velocity`` (rad/s), in
        :data:`pipeline.state.STATE_GROUPS` order.
    """
    x = _as_states(x, "state_groups", 2 if unwrap_yaw else 1)
    euler = quat_to_euler(x[..., QUATERNION])
    if unwrap_yaw:
        euler[..., 2] = np.unwrap(euler[..., 2], axis=-1)
    groups = {
        "position": x[..., POSITION].copy(),
        "velocity": x[..., VELOCITY].copy(),
        "euler": euler,
        "angular_velocity": x[..., ANGULAR_VELOCITY].copy(),
    }
    return {name: groups[name] for name in STATE_GROUPS}


def _group_errors(x: Array, x_ref: Array) -> dict[str, Array]:
    """Per-group differences ``x - x_ref`` (..., 3); Euler differences wrapped to [-pi, pi)."""
    g, g_ref = state_groups(x), state_groups(x_ref)
    out = {name: g[name] - g_ref[name] for name in g}
    out["euler"] = wrap_angle(out["euler"])
    return out


def nrmse(pred: Any, true: Any, axis: int | tuple[int, ...] | None = None) -> Array | float:
    """Normalised RMS error in percent, exactly the paper's definition.

    ``NRMSE = 100 * ||pred - true||_2 / ||true||_2`` where both 2-norms run jointly over
    ``axis`` (for Table II: the time steps and the group's three components of one window).
    This is the ratio of RMS values, as the paper's ``sqrt(||.||^2 / ||.||^2)`` form says.

    Parameters
    ----------
    pred, true : array_like, same shape
        Predicted and true values.
    axis
        Axes the norms run over; ``None`` means all.

    Returns
    -------
    float or ndarray
        NRMSE (%) over the remaining axes. Where ``||true|| == 0`` the ratio is undefined and
        the result is NaN (never inf, so it cannot pass for a large finite error). NaN or inf
        in ``pred`` propagate.
    """
    pred, true = np.asarray(pred, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if pred.shape != true.shape:
        raise DataError(f"nrmse: shapes differ, {pred.shape} vs {true.shape}")
    num = np.sqrt(np.sum((pred - true) ** 2, axis=axis))
    den = np.sqrt(np.sum(true**2, axis=axis))
    out = np.divide(100.0 * num, den, out=np.full(np.shape(num), np.nan), where=den > 0)
    return float(out) if out.ndim == 0 else out


def nrmse_by_group(x_pred: Any, x_true: Any) -> dict[str, Array]:
    """Per-window NRMSE (%) of each state group.

    Parameters
    ----------
    x_pred, x_true : array_like, shape (W, H, 13)
        Predicted and true states of ``W`` windows of ``H`` steps each.

    Returns
    -------
    dict of str to ndarray, each shape (W,)
        :func:`nrmse` over a window's ``H`` steps and the group's 3 components. For ``euler``
        the error is the wrapped angle difference and the normaliser is the true angles with
        yaw unwrapped along the window. Windows with an all-zero true group are NaN.

    Raises
    ------
    DataError
        Shapes are not (W, H, 13) alike, or the truth holds NaN/inf.
    """
    x_pred, x_true = _as_pair(x_pred, x_true, "nrmse_by_group", 3)
    if x_pred.ndim != 3:
        raise DataError(f"nrmse_by_group: expected states of shape {_SHAPES[3]}, "
                        f"got {x_pred.shape}")
    if not np.all(np.isfinite(x_true)):
        raise DataError("nrmse_by_group: true states contain NaN or inf")
    truth = state_groups(x_true, unwrap_yaw=True)
    # nrmse(true + error, true) puts the wrapped Euler error into the paper's formula unchanged.
    return {name: nrmse(truth[name] + err, truth[name], axis=(1, 2))
            for name, err in _group_errors(x_pred, x_true).items()}


def nrmse_by_horizon(x_pred: Any, x_true: Any) -> dict[str, Array]:
    """NRMSE (%) of each group over the first ``h`` steps of each window, for every ``h``.

    Entry ``[:, h - 1]`` is :func:`nrmse_by_group` of the windows cut to their first ``h``
    steps (same Euler rules), computed with cumulative sums in one pass.

    Parameters
    ----------
    x_pred, x_true : array_like, shape (W, H, 13)
        Predicted and true states.

    Returns
    -------
    dict of str to ndarray, each shape (W, H)
        NaN where the truth so far is all zero.
    """
    x_pred, x_true = _as_pair(x_pred, x_true, "nrmse_by_horizon", 3)
    if x_pred.ndim != 3:
        raise DataError(f"nrmse_by_horizon: expected states of shape {_SHAPES[3]}, "
                        f"got {x_pred.shape}")
    truth = state_groups(x_true, unwrap_yaw=True)
    out = {}
    for name, err in _group_errors(x_pred, x_true).items():
        num = np.cumsum(np.sum(err**2, axis=-1), axis=1)
        den = np.cumsum(np.sum(truth[name] ** 2, axis=-1), axis=1)
        out[name] = np.divide(100.0 * np.sqrt(num), np.sqrt(den), out=np.full(num.shape, np.nan),
                              where=den > 0)
    return out


def summarise(results: Mapping[str, Any], ddof: int = 0) -> list[dict[str, Any]]:
    """Table II rows: mean and standard deviation over windows per group, then the Mean row.

    The paper's Mean row is the mean of the group means and the mean of the group standard
    deviations (4.5895 = mean(3.2529, 4.8129, 2.4398, 7.8525), 3.8114 = mean(2.3216, 3.8608,
    2.4263, 6.6367)), not the statistics of all values pooled; this reproduces that rule.

    Parameters
    ----------
    results : mapping of str to array_like, each shape (W,)
        Per-window values per group, e.g. from :func:`nrmse_by_group`.
    ddof
        Delta degrees of freedom of the standard deviation (the paper does not say; 0 is the
        population value).

    Returns
    -------
    list of dict
        One ``{"group", "mean", "std", "n_windows"}`` row per group in input order, then the
        row ``group == MEAN_ROW`` (its ``n_windows`` is the total).

    Raises
    ------
    DataError
        No groups, a group with too few windows for ``ddof``, or NaN values (an undefined
        NRMSE: zero-norm truth or NaN prediction), named by group and window index.
    """
    if not results:
        raise DataError("summarise: no groups to summarise")
    rows = []
    for group, values in results.items():
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.size <= ddof:
            raise DataError(f"summarise: group {group!r} has {v.size} windows, needs > {ddof}")
        bad = np.flatnonzero(np.isnan(v))
        if bad.size:
            raise DataError(f"summarise: group {group!r} is NaN (zero-norm truth or NaN "
                            f"prediction) in windows {bad.tolist()}")
        rows.append({"group": str(group), "mean": float(np.mean(v)),
                     "std": float(np.std(v, ddof=ddof)), "n_windows": int(v.size)})
    rows.append({"group": MEAN_ROW,
                 "mean": float(np.mean([r["mean"] for r in rows])),
                 "std": float(np.mean([r["std"] for r in rows])),
                 "n_windows": int(sum(r["n_windows"] for r in rows))})
    return rows


def rms_error_by_group(x: Any, x_ref: Any) -> dict[str, Array | float]:
    """Tracking RMS error per state group, for closed-loop comparisons.

    Parameters
    ----------
    x, x_ref : array_like, shape (..., T, 13)
        Flown and reference states.

    Returns
    -------
    dict of str to float or ndarray of shape (...)
        ``sqrt(mean over the T steps and the 3 components of (x - x_ref)^2)`` per group, in
        the group's units (m, m/s, rad, rad/s); Euler differences wrapped to [-pi, pi).
        A float when ``x`` is (T, 13).
    """
    x, x_ref = _as_pair(x, x_ref, "rms_error_by_group", 2)
    out: dict[str, Array | float] = {}
    for name, err in _group_errors(x, x_ref).items():
        rms = np.sqrt(np.mean(err**2, axis=(-2, -1)))
        out[name] = float(rms) if rms.ndim == 0 else rms
    return out


def error_by_group(x: Any, x_ref: Any) -> dict[str, Array]:
    """Per-step error per state group, the quantity :func:`rms_error_by_group` averages.

    Parameters
    ----------
    x, x_ref : array_like, shape (..., T, 13)
        Flown (or predicted) and reference (or true) states.

    Returns
    -------
    dict of str to ndarray, shape (..., T)
        ``sqrt(mean over the 3 components of (x - x_ref)^2)`` at each step, in the group's units
        (m, m/s, rad, rad/s); Euler differences wrapped to [-pi, pi).
    """
    x, x_ref = _as_pair(x, x_ref, "error_by_group", 2)
    return {name: np.sqrt(np.mean(err**2, axis=-1)) for name, err in _group_errors(x, x_ref).items()}


def signal_rms_by_group(x_true: Any) -> dict[str, Array]:
    """RMS of the true signal per window and group (the NRMSE's denominator over ``sqrt(3 H)``).

    Parameters
    ----------
    x_true : array_like, shape (W, H, 13)
        True states of ``W`` windows.

    Returns
    -------
    dict of str to ndarray, each shape (W,)
        In the group's units (m, m/s, rad with yaw unwrapped along the window, rad/s). Where it
        is small against the error, the NRMSE of that group is inflated by its denominator.
    """
    x_true = _as_states(x_true, "signal_rms_by_group", 3)
    return {name: np.sqrt(np.mean(g**2, axis=(1, 2)))
            for name, g in state_groups(x_true, unwrap_yaw=True).items()}


def bootstrap_mean_ci(values: Any, clusters: Any | None = None, n_boot: int = 2000, level: float = 0.95,
                      rng: np.random.Generator | None = None) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean of ``values``.

    With ``clusters`` (one label per value, e.g. the flight a window came from) whole clusters
    are resampled with replacement, so windows of one flight, which are correlated, count as
    one draw: the interval is about the mean over flights like these, not over windows.

    Parameters
    ----------
    values : array_like, shape (n,)
        Finite samples.
    clusters : array_like, shape (n,), optional
        Cluster label of each value.
    n_boot : int
        Bootstrap resamples.
    level : float
        Coverage in (0, 1).
    rng
        Seeded generator (default ``default_rng(0)``).

    Returns
    -------
    (low, high) : floats
        ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the resampled means.

    Raises
    ------
    DataError
        Empty or non-finite values, mismatched clusters, ``n_boot < 1`` or ``level`` outside (0, 1).
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise DataError(f"bootstrap_mean_ci: needs finite values, got {v.size} with non-finite "
                        f"{int(np.sum(~np.isfinite(v)))}")
    if not (isinstance(n_boot, (int, np.integer)) and n_boot >= 1):
        raise DataError(f"bootstrap_mean_ci: n_boot must be >= 1, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise DataError(f"bootstrap_mean_ci: level must be in (0, 1), got {level!r}")
    rng = rng if rng is not None else np.random.default_rng(0)
    if clusters is None:
        sums, counts = v, np.ones_like(v)
    else:
        labels = np.asarray(clusters).reshape(-1)
        if labels.shape != v.shape:
            raise DataError(f"bootstrap_mean_ci: {labels.size} cluster labels for {v.size} values")
        _, inverse = np.unique(labels, return_inverse=True)
        sums, counts = np.bincount(inverse, weights=v), np.bincount(inverse).astype(np.float64)
    pick = rng.integers(0, sums.size, size=(int(n_boot), sums.size))
    means = sums[pick].sum(axis=1) / counts[pick].sum(axis=1)
    low, high = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(low), float(high)
