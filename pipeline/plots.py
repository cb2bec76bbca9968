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


def plot_spectrum(eig_open: ArrayLike, eig_closed: ArrayLike | None = None, n_excluded: int = 0,
                  title: str = "") -> Figure:
    """Eigenvalues of ``A`` and of ``A - B K`` against the unit circle (the paper's Fig. 2).

    Parameters
    ----------
    eig_open : (p,) array_like of complex
        Eigenvalues of the identified lifted ``A`` (left column).
    eig_closed : (q,) array_like of complex, optional
        Eigenvalues of the closed loop ``A - B K`` (right column; ``None`` for a model no gain
        is designed on, e.g. the predictor, drawn alone); the last ``n_excluded`` are the modes
        the design excluded as uncontrollable, which no gain moves.
    n_excluded : int
        How many of ``eig_closed`` (at its end) were excluded.
    title : str
        Which model this is (figure title).

    Returns
    -------
    Figure
        Top row: the whole plane; bottom row: a zoom on the unit circle near 1, where most of
        a Koopman model's eigenvalues sit (the window fits every eigenvalue within 0.2 of 1).
        Eigenvalues on or outside the unit circle (``|lambda| >= 1`` up to
        :data:`~pipeline.control_design.UNIT_CIRCLE_SLACK`) are red, excluded modes are orange
        squares, the spectral radius is in each title.
    """
    open_ = np.asarray(eig_open, dtype=np.complex128).ravel()
    panels = [("(a) open loop: eig(A)", open_, np.zeros(open_.size, dtype=bool))]
    if eig_closed is not None:
        closed = np.asarray(eig_closed, dtype=np.complex128).ravel()
        excluded = np.zeros(closed.size, dtype=bool)
        if n_excluded:
            excluded[closed.size - n_excluded:] = True
        panels.append(("(b) closed loop: eig(A - BK)", closed, excluded))
    fig = _new_figure(4.0 * len(panels) + (1.5 if len(panels) == 1 else 0.0), 8.5)
    axes = fig.subplots(2, len(panels), squeeze=False)
    circle = np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 7201))
    for col, (panel, lam, skip) in enumerate(panels):
        radius = float(np.max(np.abs(lam))) if lam.size else 0.0
        near = lam[np.abs(lam - 1.0) < 0.2]
        half = max(1.3 * float(np.max(np.abs(near - 1.0))) if near.size else 0.0, 1e-3)
        for row, ax in enumerate(axes[:, col]):
            outside = (np.abs(lam) >= 1.0 - UNIT_CIRCLE_SLACK) & ~skip
            inside = ~outside & ~skip
            ax.plot(circle.real, circle.imag, color="0.4", linewidth=0.8, linestyle="--", label="unit circle")
            for which, style in ((inside, {"marker": "x", "s": 24, "color": "tab:blue", "label": r"$|\lambda| < 1$"}),
                                 (outside, {"marker": "x", "s": 24, "color": "tab:red", "label": r"$|\lambda| \geq 1$"}),
                                 (skip, {"marker": "s", "s": 30, "facecolors": "none", "edgecolors": "tab:orange",
                                         "label": "excluded (uncontrollable)"})):
                if which.any():  # an empty class gets no legend entry
                    ax.scatter(lam.real[which], lam.imag[which], linewidths=1.0, **style)
            ax.axhline(0.0, color="0.8", linewidth=0.5, zorder=0)
            ax.axvline(0.0, color="0.8", linewidth=0.5, zorder=0)
            if row == 0:
                extent = max(1.15, 1.05 * radius)
                ax.set_xlim(-extent, extent)
                ax.set_ylim(-extent, extent)
                ax.set_title(f"{panel}\nspectral radius {radius:.6f}", fontsize=10)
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
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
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
    + [("euler", i, rf"$\{c}$", "rad") for i, c in enumerate(("phi", "theta", "psi"))]
    + [("angular_velocity", i, rf"$\omega_{c}$", "rad/s") for i, c in enumerate("xyz")]
)


#: Smallest y span of a state panel per group (m, m/s, rad, rad/s; the tables' units): below it,
#: differences are negligible for a quadrotor, and autoscaling would blow rounding-level errors up
#: to full height (the error figures show those on a log axis).
MIN_PANEL_SPAN: dict[str, float] = {"position": 0.2, "velocity": 0.2, "euler": 0.035, "angular_velocity": 0.2}


def plot_state_grid(t: ArrayLike, series: list[tuple[str, ArrayLike, dict]], title: str = "") -> Figure:
    """The 12 physical states in a 4 x 3 grid (the paper's Fig. 3 layout).

    Parameters
    ----------
    t : (T,) array_like
        Time, s.
    series : list of (label, x, style)
        Each ``x`` (T', 13) states, T' <= T: a shorter series (a flight that diverged) is drawn
        over ``t[:T']`` and its last state marked with a cross. Euler angles (ZYX, from the
        quaternion, yaw unwrapped) are drawn in radians, as in the tables. ``style`` is passed
        to ``Axes.plot``.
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
        fig.suptitle(title, fontsize=10)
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
        ax.set_title(title, fontsize=10)
    return fig


def plot_nrmse_horizon(
    steps: ArrayLike, curves: dict[str, tuple[ArrayLike, ArrayLike]], dt: float,
    marks: tuple[int, ...] = (), paper_mean: float | None = None, title: str = "",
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
    title : str
        Figure title.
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
    if title:
        ax.set_title(title, fontsize=10)
    return fig


#: Units of the state groups (the tables' and :func:`pipeline.metrics.error_by_group`'s).
GROUP_UNITS = {"position": "m", "velocity": "m/s", "euler": "rad", "angular_velocity": "rad/s"}


def plot_errors(t: ArrayLike, series: list[tuple[str, dict[str, ArrayLike], dict]], title: str = "",
                xlabel: str = "t (s)") -> Figure:
    """Error per state group against time on log axes, one line per series: where the flown or
    predicted curves of a state grid lie on top of each other, this is where they differ.

    Parameters
    ----------
    t : (T,) array_like
        Time, s.
    series : list of (label, errors, style)
        ``errors`` maps each group of :data:`GROUP_UNITS` to an (F, T) array of per-step errors
        (:func:`pipeline.metrics.error_by_group`) over F flights or windows, NaN where a flight
        no longer flies (diverged). The line is the median over F, the band spans the 10th to
        90th percentile; with one flight it is that flight's error.
    title : str
        Figure title.
    xlabel : str
        Label of the time axis.
    """
    t = np.asarray(t, dtype=np.float64)
    fig = _new_figure(10.0, 6.5)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for ax, (group, unit) in zip(axes, GROUP_UNITS.items()):
        for label, errors, style in series:
            err = np.atleast_2d(np.asarray(errors[group], dtype=np.float64))
            # A log axis has no zero: steps with an exact match (e.g. a zero initial offset) are
            # left out, as are steps where no flight flies any more (no column is all NaN).
            err = np.where(err > 0, err, np.nan)
            alive = np.isfinite(err).any(axis=0)
            if not alive.any():
                continue
            mid = np.nanmedian(err[:, alive], axis=0)
            low, high = np.nanpercentile(err[:, alive], [10.0, 90.0], axis=0)
            n = err.shape[0]
            (line,) = ax.plot(t[alive], mid, linewidth=1.0, label=label if n == 1 else f"{label} (median of {n})",
                              **style)
            if n > 1:
                ax.fill_between(t[alive], low, high, color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set_yscale("log")
        ax.set_ylabel(f"{group.replace('_', ' ')} error ({unit})")
        ax.grid(True, which="both", linewidth=0.3)
    for ax in axes[2:]:
        ax.set_xlabel(xlabel)
    axes[0].legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig

