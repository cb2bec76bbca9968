"""Which closed-loop modes are slow, and which observables they live on.

The spectrum figure shows where the closed-loop eigenvalues are; this says what they are: for
the modes nearest the unit circle, the lifted coordinates that carry most of each eigenvector.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Columns of :func:`slow_modes` rows, in table order.
SLOW_MODE_COLUMNS: tuple[str, ...] = ("rank", "eigenvalue", "modulus", "decay_steps", "excluded", "observables")


def slow_modes(
    A: ArrayLike,
    B: ArrayLike,
    K_lifted: ArrayLike,
    names: Sequence[str],
    excluded: ArrayLike = (),
    n_modes: int = 8,
    n_observables: int = 3,
    constant_column: int | None = None,
) -> list[dict[str, Any]]:
    """The ``n_modes`` slowest modes of the lifted closed loop ``A - B K_lifted``.

    Parameters
    ----------
    A, B
        (p, p), (p, m) identified lifted model.
    K_lifted
        (m, p) gain on the lifted deviation (``u = u_ref - K_lifted (z - z_ref)``).
    names
        (p,) observable names.
    excluded
        Eigenvalues the design excluded as uncontrollable (they keep their open-loop value);
        a mode within 1e-6 of one is flagged.
    n_modes, n_observables
        How many modes, and how many observables per mode, to list.
    constant_column
        Index of the constant observable; its mode (eigenvalue 1, the constant itself) is not a
        dynamic mode and is left out.

    Returns
    -------
    list of dict
        Slowest first (largest modulus): ``rank``, ``eigenvalue`` (str, ``a+bj``), ``modulus``,
        ``decay_steps`` (steps to shrink by e, ``-1/ln|lambda|``; inf on or outside the unit
        circle), ``excluded`` (bool) and ``observables``: the ``n_observables`` coordinates with
        the largest share of the unit eigenvector's squared magnitude, as ``name (share %)``.
        Conjugate pairs are listed once (the one with positive imaginary part).
    """
    A, B, K = (np.asarray(a, dtype=np.float64) for a in (A, B, K_lifted))
    closed = A - B @ K
    eigvals, eigvecs = np.linalg.eig(closed)
    excluded = np.asarray(excluded, dtype=np.complex128).ravel()
    keep = eigvals.imag >= -1e-12 * np.maximum(1.0, np.abs(eigvals))
    if constant_column is not None:
        share = np.abs(eigvecs[constant_column]) ** 2 / np.sum(np.abs(eigvecs) ** 2, axis=0)
        keep &= share < 0.5
    order = [i for i in np.argsort(-np.abs(eigvals), kind="stable") if keep[i]][:n_modes]
    rows = []
    for rank, i in enumerate(order, start=1):
        lam, vec = eigvals[i], eigvecs[:, i]
        weight = np.abs(vec) ** 2 / np.sum(np.abs(vec) ** 2)
        top = np.argsort(-weight, kind="stable")[:n_observables]
        modulus = float(np.abs(lam))
        rows.append({
            "rank": rank,
            "eigenvalue": f"{lam.real:.6f}{lam.imag:+.6f}j",
            "modulus": modulus,
            "decay_steps": float(-1.0 / np.log(modulus)) if 0.0 < modulus < 1.0 else float("inf"),
            "excluded": bool(excluded.size and np.min(np.abs(excluded - lam)) < 1e-6),
            "observables": ", ".join(f"{names[j]} ({100 * weight[j]:.0f} %)" for j in top),
        })
    return rows
