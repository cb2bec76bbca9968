"""Figures of the paper, built as matplotlib :class:`~matplotlib.figure.Figure` objects.

Plot functions return a Figure and know nothing about where it goes; :func:`save_figure` writes
it as PNG and PDF with fixed size, resolution and metadata so that reruns are byte-identical.
Figures are rendered with the Agg canvas directly (no pyplot, hence no global backend state
and no figure registry that would keep figures alive).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from pipeline.control_design import UNIT_CIRCLE_SLACK

#: Resolution of saved raster images (dots per inch).
DPI = 150

# Timestamps and version strings are what differs between two saves of the same figure.
_PNG_METADATA: dict[str, str | None] = {"Software": None}
_PDF_METADATA: dict[str, str | None] = {"CreationDate": None, "Creator": None, "Producer": None}


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path_without_ext: str | Path) -> tuple[Path, Path]:
    """Write ``fig`` as ``<path>.png`` and ``<path>.pdf``, deterministically.

    Parameters
    ----------
    fig
        Figure to save.
    path_without_ext
        Destination without extension; its folder must exist.

    Returns
    -------
    (Path, Path)
        The PNG and PDF paths written.
    """
    base = Path(path_without_ext)
    png = base.with_name(base.name + ".png")
    pdf = base.with_name(base.name + ".pdf")
    fig.savefig(png, format="png", dpi=DPI, metadata=_PNG_METADATA)
    fig.savefig(pdf, format="pdf", metadata=_PDF_METADATA)
    return png, pdf


def plot_spectrum(eig_open: ArrayLike, eig_closed: ArrayLike) -> Figure:
    """Eigenvalues of ``A`` and of ``A - B K`` against the unit circle (the paper's Fig. 2).

    Parameters
    ----------
    eig_open : (p,) array_like of complex
        Eigenvalues of the identified lifted ``A`` (panel a, left).
    eig_closed : (q,) array_like of complex
        Eigenvalues of the closed loop ``A - B K`` (panel b, right).

    Returns
    -------
    Figure
        Two square panels; eigenvalues on or outside the unit circle (``|lambda| >= 1`` up to
        :data:`~pipeline.control_design.UNIT_CIRCLE_SLACK`) are drawn in red, the spectral
        radius is in each title.
    """
    fig = _new_figure(8.0, 4.0)
    axes = fig.subplots(1, 2)
    circle = np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 721))
    panels = (("(a) open loop: eig(A)", eig_open), ("(b) closed loop: eig(A - BK)", eig_closed))
    for ax, (title, eig) in zip(axes, panels):
        lam = np.asarray(eig, dtype=np.complex128).ravel()
        radius = float(np.max(np.abs(lam))) if lam.size else 0.0
        outside = np.abs(lam) >= 1.0 - UNIT_CIRCLE_SLACK
        ax.plot(circle.real, circle.imag, color="0.4", linewidth=0.8, linestyle="--",
                label="unit circle")
        ax.scatter(lam.real[~outside], lam.imag[~outside], marker="x", s=24,
                   color="tab:blue", linewidths=1.0, label=r"$|\lambda| < 1$")
        ax.scatter(lam.real[outside], lam.imag[outside], marker="x", s=24,
                   color="tab:red", linewidths=1.0, label=r"$|\lambda| \geq 1$")
        extent = max(1.15, 1.05 * radius)
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        ax.axhline(0.0, color="0.8", linewidth=0.5, zorder=0)
        ax.axvline(0.0, color="0.8", linewidth=0.5, zorder=0)
        ax.set_xlabel(r"Re $\lambda$")
        ax.set_ylabel(r"Im $\lambda$")
        ax.set_title(f"{title}\nspectral radius {radius:.4f}", fontsize=10)
    # One legend for both panels: a panel may have no marginal eigenvalue to label.
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=3,
               fontsize=8, frameon=False)
    return fig
