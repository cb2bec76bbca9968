"""Figure files: the PDF is drawn with the layout the PNG's draw found (constrained layout runs
once per figure, not once per format), and the figure keeps its layout engine afterwards."""

from __future__ import annotations

import numpy as np

from pipeline import plots
from pipeline.figure_files import save_figure


def _positions(fig) -> np.ndarray:
    return np.array([ax.get_position().bounds for ax in fig.axes])


def test_pdf_reuses_the_png_layout(tmp_path):
    t = np.linspace(0.0, 2.0, 201)
    x = np.zeros((t.size, 13))
    x[:, 6] = 1.0
    x[:, 0] = np.sin(t)
    fig = plots.plot_state_grid(t, [("a", x, {}), ("b", 2 * x, {"linestyle": "--"})], title="layout")
    engine = fig.get_layout_engine()
    placed = []
    savefig = fig.savefig

    def recording(fh, **kwargs):
        savefig(fh, **kwargs)
        placed.append((kwargs["format"], _positions(fig), fig.get_layout_engine()))

    fig.savefig = recording
    png, pdf = save_figure(fig, tmp_path / "grid")
    assert png.read_bytes().startswith(b"\x89PNG") and pdf.read_bytes().startswith(b"%PDF")
    (fmt_png, at_png, engine_png), (fmt_pdf, at_pdf, engine_pdf) = placed
    assert (fmt_png, fmt_pdf) == ("png", "pdf")
    assert engine_png is engine  # the PNG is laid out by the figure's own (constrained) layout
    assert engine_pdf is not engine and type(engine_pdf).__name__ == "PlaceHolderLayoutEngine"
    # Laid out once: the PDF's axes are exactly where the PNG's draw put them ...
    np.testing.assert_array_equal(at_pdf, at_png)
    # ... which is not where an undrawn figure has them (the layout did run) ...
    assert np.abs(at_png - _positions(plots.plot_state_grid(t, [("a", x, {})]))).max() > 1e-2
    # ... and the figure gets its engine back.
    assert fig.get_layout_engine() is engine
