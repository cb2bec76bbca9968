"""Figures of the paper, built as matplotlib :class:`~matplotlib.figure.Figure` objects.

Plot functions return a Figure and know nothing about where it goes;
:func:`pipeline.figure_files.save_figure` writes it as PNG and PDF with fixed size, resolution
and metadata so that reruns are byte-identical.
Figures are rendered with the Agg canvas directly (no pyplot, hence no global backend state
and no figure registry that would keep figures alive).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from pipeline.control_design import UNIT_CIRCLE_SLACK

from pipeline.figure_files import DPI

if TYPE_CHECKING:
    from matplotlib.figure import Figure



def preload() -> None:
    """Import what drawing and saving any of these figures needs (matplotlib is otherwise
    imported by the first figure), e.g. before forking processes that draw: a forked child
    should not import."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.backends.backend_pdf  # noqa: F401
    import matplotlib.figure  # noqa: F401
    import mpl_toolkits.mplot3d  # noqa: F401


def _new_figure(width_in: float, height_in: float) -> Figure:
    # matplotlib only when a figure is drawn (it is most of a stage's import time).
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_spectrum(eig_open: ArrayLike, eig_closed: ArrayLike, n_excluded: int = 0) -> Figure:
    """Eigenvalues of ``A`` and of ``A - B K`` against the unit circle (the paper's Fig. 2).

    Parameters
    ----------
    eig_open : (p,) array_like of complex
        Eigenvalues of the identified lifted ``A`` (left column).
    eig_closed : (q,) array_like of complex
        Eigenvalues of the closed loop ``A - B K`` (right column); the last ``n_excluded`` are
        the modes the design excluded as uncontrollable, which no gain moves.
    n_excluded : int
        How many of ``eig_closed`` (at its end) were excluded.

    Returns
    -------
    Figure
        Top row: the whole plane; bottom row: a zoom on the unit circle near 1, where most of
        a Koopman model's eigenvalues sit (the window fits every eigenvalue within 0.2 of 1).
        Eigenvalues on or outside the unit circle (``|lambda| >= 1`` up to
        :data:`~pipeline.control_design.UNIT_CIRCLE_SLACK`) are red, excluded modes are orange
        squares, the spectral radius is in each title.
    """
    fig = _new_figure(8.0, 8.0)
    axes = fig.subplots(2, 2)
    circle = np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 7201))
    closed = np.asarray(eig_closed, dtype=np.complex128).ravel()
    excluded = np.zeros(closed.size, dtype=bool)
    if n_excluded:
        excluded[closed.size - n_excluded:] = True
    panels = (("(a) open loop: eig(A)", np.asarray(eig_open, dtype=np.complex128).ravel(),
               np.zeros(np.size(eig_open), dtype=bool)),
              ("(b) closed loop: eig(A - BK)", closed, excluded))
    for col, (title, lam, skip) in enumerate(panels):
        radius = float(np.max(np.abs(lam))) if lam.size else 0.0
        near = lam[np.abs(lam - 1.0) < 0.2]
        half = max(1.3 * float(np.max(np.abs(near - 1.0))) if near.size else 0.0, 1e-3)
        for row, ax in enumerate(axes[:, col]):
            outside = (np.abs(lam) >= 1.0 - UNIT_CIRCLE_SLACK) & ~skip
            inside = ~outside & ~skip
            ax.plot(circle.real, circle.imag, color="0.4", linewidth=0.8, linestyle="--", label="unit circle")
            ax.scatter(lam.real[inside], lam.imag[inside], marker="x", s=24, color="tab:blue",
                       linewidths=1.0, label=r"$|\lambda| < 1$")
            ax.scatter(lam.real[outside], lam.imag[outside], marker="x", s=24, color="tab:red",
                       linewidths=1.0, label=r"$|\lambda| \geq 1$")
            ax.scatter(lam.real[skip], lam.imag[skip], marker="s", s=30, facecolors="none",
                       edgecolors="tab:orange", linewidths=1.0, label="excluded (uncontrollable)")
            ax.axhline(0.0, color="0.8", linewidth=0.5, zorder=0)
            ax.axvline(0.0, color="0.8", linewidth=0.5, zorder=0)
            if row == 0:
                extent = max(1.15, 1.05 * radius)
                ax.set_xlim(-extent, extent)
                ax.set_ylim(-extent, extent)
                ax.set_title(f"{title}\nspectral radius {radius:.6f}", fontsize=10)
            else:
                ax.set_xlim(1.0 - half, 1.0 + half)
                ax.set_ylim(-half, half)
                ax.set_title(f"zoom at 1: {near.size} of {lam.size} eigenvalues within 0.2", fontsize=9)
            ax.set_aspect("equal")
            ax.set_xlabel(r"Re $\lambda$")
            ax.set_ylabel(r"Im $\lambda$")
    # One legend for all panels: a panel may have no marginal or excluded eigenvalue to label.
    handles, labels = [], []
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncols=4, fontsize=8, frameon=False)
    return fig


def diverged_label(name: str, note: str, t: ArrayLike, n_states: int) -> str:
    """Legend label of a flown series: ``name``, with the time it diverged if ``note`` says so."""
    if not note:
        return name
    return f"{name} (diverged at t = {float(np.asarray(t)[max(n_states - 1, 0)]):.2f} s)"


#: Panels of the 12-state grid: (group, component index, label, unit), in the paper's order.
_STATE_PANELS = (
    [("position", i, f"${c}$", "m") for i, c in enumerate("xyz")]
    + [("velocity", i, rf"$\dot{{{c}}}$", "m/s") for i, c in enumerate("xyz")]
    + [("euler", i, rf"$\{c}$", "deg") for i, c in enumerate(("phi", "theta", "psi"))]
    + [("angular_velocity", i, rf"$\omega_{c}$", "rad/s") for i, c in enumerate("xyz")]
)


#: Smallest y span of a state panel per group (m, m/s, deg, rad/s): below it, differences are
#: negligible for a quadrotor, and autoscaling would blow rounding-level errors up to full height.
MIN_PANEL_SPAN: dict[str, float] = {"position": 0.2, "velocity": 0.2, "euler": 2.0, "angular_velocity": 0.2}


def plot_state_grid(t: ArrayLike, series: list[tuple[str, ArrayLike, dict]], title: str = "") -> Figure:
    """The 12 physical states in a 4 x 3 grid (the paper's Fig. 3 layout).

    Parameters
    ----------
    t : (T,) array_like
        Time, s.
    series : list of (label, x, style)
        Each ``x`` (T', 13) states, T' <= T: a shorter series (a flight that diverged) is drawn
        over ``t[:T']`` and its last state marked with a cross. Euler angles (ZYX, from the
        quaternion, yaw unwrapped) are drawn in degrees. ``style`` is passed to ``Axes.plot``.
    title : str
        Figure title.

    Notes
    -----
    Each panel spans at least :data:`MIN_PANEL_SPAN` of its group, centred on the data.
    """
    from pipeline.metrics import state_groups

    t = np.asarray(t, dtype=np.float64)
    fig = _new_figure(11.0, 9.0)
    axes = fig.subplots(4, 3, sharex=True)
    groups = [(label, state_groups(np.asarray(x)[None], unwrap_yaw=True), style)
              for label, x, style in series if len(x)]
    for ax, (group, i, name, unit) in zip(axes.ravel(), _STATE_PANELS):
        full = []
        for label, g, style in groups:
            y = g[group][0, :, i]
            y = np.degrees(y) if group == "euler" else y
            ax.plot(t[: len(y)], y, label=label, linewidth=1.0, **style)
            if len(y) < len(t):
                ax.axvline(t[len(y) - 1], color=style.get("color"), linewidth=0.8, linestyle=":")
                ax.plot(t[len(y) - 1], y[-1], marker="x", markersize=7, color=style.get("color"))
            else:
                full.append(y)
        if full and len(full) < len(groups):
            # A diverging series runs off to the divergence bounds; the panel keeps the scale of
            # the complete ones, and the dotted line marks where the other stopped.
            low, high = float(np.min(full)), float(np.max(full))
            pad = 0.3 * (high - low)
            ax.set_ylim(low - pad, high + pad)
        low, high = ax.get_ylim()
        if high - low < MIN_PANEL_SPAN[group]:
            mid = 0.5 * (low + high)
            ax.set_ylim(mid - MIN_PANEL_SPAN[group] / 2, mid + MIN_PANEL_SPAN[group] / 2)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(True, linewidth=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title)
    return fig


def plot_flight_3d(series: list[tuple[str, ArrayLike, dict]], title: str = "") -> Figure:
    """Flown paths in 3D: ``series`` of (label, positions (T', 3) in m, plot style); a path
    shorter than the longest (a diverged flight) ends in a cross."""
    fig = _new_figure(6.0, 5.5)
    ax = fig.add_subplot(projection="3d")
    n_max = max((len(p) for _, p, _ in series), default=0)
    for label, p, style in series:
        p = np.asarray(p, dtype=np.float64)
        if not len(p):
            continue
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label=label, linewidth=1.0, **style)
        if len(p) < n_max:  # stopped early: diverged
            ax.scatter(*p[-1], marker="x", s=40, color=style.get("color"))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="best", fontsize=7)
    if title:
        ax.set_title(title)
    return fig


def plot_nrmse_horizon(
    steps: ArrayLike, curves: dict[str, tuple[ArrayLike, ArrayLike]], dt: float,
    marks: tuple[int, ...] = (), paper_mean: float | None = None,
) -> Figure:
    """Mean NRMSE (%) against prediction horizon, one line per state group with a +-1 std band.

    Parameters
    ----------
    steps : (H,) array_like
        Horizons in steps.
    curves : dict of group -> (mean (H,), std (H,))
        NRMSE over windows, %.
    dt : float
        Step, s (for the top axis in seconds).
    marks : tuple of int
        Horizons to mark with vertical lines (the evaluated ones).
    paper_mean : float, optional
        The paper's mean NRMSE (%), drawn as a horizontal reference line; where the mean of the
        groups (thick black) first exceeds it is marked.
    """
    steps = np.asarray(steps, dtype=np.float64)
    fig = _new_figure(7.0, 4.5)
    ax = fig.subplots()
    # The Mean row of Table II is the mean of the group means: its curve is what a claim such
    # as "under the paper's mean up to H steps" is read from.
    overall = np.mean([np.asarray(mean) for mean, _ in curves.values()], axis=0)
    ax.plot(steps, overall, color="black", linewidth=2.0, label="mean of the groups")
    if paper_mean is not None:
        crossing = np.flatnonzero(overall > paper_mean)
        if crossing.size:
            h = int(steps[crossing[0]])
            ax.axvline(h, color="black", linewidth=0.8, linestyle="-.",
                       label=f"mean passes the paper's at {h} steps")
    for group, (mean, std) in curves.items():
        mean, std = np.asarray(mean), np.asarray(std)
        (line,) = ax.plot(steps, mean, label=group, linewidth=1.2)
        # A log axis cannot show mean - std <= 0: the band then stops at a tenth of the mean.
        ax.fill_between(steps, np.maximum(mean - std, mean / 10), mean + std, color=line.get_color(), alpha=0.15)
    for h in marks:
        ax.axvline(h, color="0.5", linewidth=0.8, linestyle=":")
    if paper_mean is not None:
        ax.axhline(paper_mean, color="tab:red", linewidth=0.8, linestyle="--", label="paper mean (Table II)")
    ax.set_yscale("log")
    ax.set_xlabel("horizon (steps)")
    ax.set_ylabel("NRMSE (%)")
    top = ax.secondary_xaxis("top", functions=(lambda s: s * dt, lambda s: s / dt))
    top.set_xlabel("horizon (s)")
    ax.grid(True, which="both", linewidth=0.3)
    ax.legend(loc="best", fontsize=7)
    return fig
