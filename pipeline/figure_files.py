"""Figures to files: PNG and PDF, atomically, with the same bytes on every run.

Kept apart from :mod:`pipeline.plots` so that writing a figure does not make a stage depend on
how figures are drawn (each stage's source hash follows its imports).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.artifacts import atomic_write

#: Resolution of saved raster images (dots per inch).
DPI = 150

# Timestamps and version strings are what differs between two saves of the same figure.
_PNG_METADATA: dict[str, str | None] = {"Software": None}
_PDF_METADATA: dict[str, str | None] = {"CreationDate": None, "Creator": None, "Producer": None}


def save_figure(fig: Any, path_without_ext: str | Path) -> tuple[Path, Path]:
    """Write ``fig`` as ``<path>.png`` and ``<path>.pdf``, deterministically.

    Parameters
    ----------
    fig
        Figure to save.
    path_without_ext
        Destination without extension; its folder is created if needed. Each file is written
        atomically (:func:`pipeline.artifacts.atomic_write`).

    Returns
    -------
    (Path, Path)
        The PNG and PDF paths written.
    """
    base = Path(path_without_ext)
    png = base.with_name(base.name + ".png")
    pdf = base.with_name(base.name + ".pdf")
    engine = fig.get_layout_engine()
    try:
        for path, fmt, metadata in ((png, "png", _PNG_METADATA), (pdf, "pdf", _PDF_METADATA)):
            with atomic_write(path) as fh:
                fig.savefig(fh, format=fmt, dpi=DPI, metadata=metadata)
            # The PNG's draw has placed the axes (constrained layout measures every text, about
            # a third of a figure's draw); the PDF keeps that placement instead of redoing it.
            fig.set_layout_engine("none")
    finally:
        fig.set_layout_engine(engine)
    return png, pdf
