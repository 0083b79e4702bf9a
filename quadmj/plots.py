"""The report's plots as PNG files (written atomically).

Drawn for speed. The trajectory-generation and tracking plots are ``quadmj.chart``
charts, laid out by hand and painted without matplotlib (the four plots of ``quadmj
optimize`` take ~0.2 s, not 3 s; the three of ``quadmj track`` ~0.3 s, not 1.4 s). The
output-feedback plot (a shaded 2-sigma band) is a ``matplotlib.figure.Figure`` on an Agg
canvas (no pyplot, no GUI backend), with fixed margins instead of a layout engine,
plain-text symbols instead of mathtext, and long curves thinned to at most ~2 points per
pixel column before drawing.

Trajectory generation (chapter 3): ``plot_trajectory`` (optimal vs desired, all states and
inputs; optionally intermediate iterates), ``plot_armijo`` (cost along the step size with
the sufficient-decrease line), ``plot_convergence`` (descent-direction norm and cost along
the iterations, semilog). Tracking (chapter 4): ``plot_tracking`` (closed loop vs optimal),
``plot_tracking_errors`` (errors for several initial conditions), ``plot_inputs`` (inputs
with their bounds); output feedback: ``plot_estimation`` (true vs estimated states).
"""

from __future__ import annotations

import itertools
import os
import pathlib
import sys
from collections.abc import Mapping, Sequence

import numpy as np

from quadmj.chart import Chart, Panel, thin
from quadmj.checks import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS
from quadmj.io import atomic_path

__all__ = [
    "plot_armijo",
    "plot_convergence",
    "plot_estimation",
    "plot_inputs",
    "plot_tracking",
    "plot_tracking_errors",
    "plot_trajectory",
]

_LABELS = {
    "xp": "xₚ",
    "yp": "yₚ",
    "alpha": "α",
    "theta": "θ",
    "vx": "vₓ",
    "vy": "v_y",
    "w_alpha": "ω_α",
    "w_theta": "ω_θ",
    "Fs": "Fₛ",
    "Fd": "F_d",
}
_COLORS = {"opt": "#1f5fbf", "ref": "#d62728", "sys": "#2ca02c", "bound": "#7f7f7f"}


_DPI = 110


def _figure(figsize, title: str | None = None, **margins):
    """An Agg-backed Figure (no pyplot) with fixed margins (fractions of the figure)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=_DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(**margins)
    if title:
        fig.suptitle(title, y=0.995, va="top")
    return fig


def _pyplot():
    """pyplot on the Agg backend (for modules that draw with it, e.g. ``quadmj.mpc.plots``;
    the plots here use ``_figure``, which needs no pyplot)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path)
    with atomic_path(path, ".png") as tmp:
        # zlib level 1: ~4x faster to encode than the default 6, files ~1.3x larger
        fig.savefig(tmp, dpi=_DPI, format="png", pil_kwargs={"compress_level": 1})
    plt = sys.modules.get("matplotlib.pyplot")
    if plt is not None:  # a pyplot figure: release it (a no-op for the others)
        plt.close(fig)
    return path


def _line(ax, t, y, *args, **kwargs):
    """ax.plot of the curve thinned to ~2 samples per pixel column (``chart.thin``)."""
    tt, yy = thin(np.asarray(t, dtype=float), np.asarray(y, dtype=float), 600.0)
    return ax.plot(tt, yy, *args, **kwargs)


def _label(ax, i: int) -> None:
    names = STATE_NAMES + INPUT_NAMES
    units = STATE_UNITS + INPUT_UNITS
    ax.set_ylabel(f"{_LABELS[names[i]]} [{units[i]}]")
    _ticks(ax)


def _ticks(ax, *, integer_x: bool = False) -> None:
    """A grid and few ticks (at most ~5 per axis, no minor ticks on log axes): ticks are
    matplotlib's costliest artists."""
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullLocator

    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(5, integer=integer_x))
    if ax.get_yscale() == "log":
        ax.yaxis.set_major_locator(LogLocator(numticks=6))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:.0e}"))  # no mathtext
    else:
        ax.yaxis.set_major_locator(MaxNLocator(5))


def _state_grid(title: str) -> tuple[Chart, list[Panel]]:
    """The 5 x 2 panels of the 8 states and 2 inputs (shared time axis), labelled."""
    chart = Chart((11, 11), title=title, dpi=_DPI)
    panels = chart.grid(
        5, 2, left=0.08, right=0.985, bottom=0.05, top=0.955, hspace=0.12, wspace=0.22
    )
    names, units = STATE_NAMES + INPUT_NAMES, STATE_UNITS + INPUT_UNITS
    for i, p in enumerate(panels):
        p.ylabel = f"{_LABELS[names[i]]} [{units[i]}]"
    for p in panels[-2:]:
        p.xlabel = "t [s]"
    return chart, panels


def plot_trajectory(
    path,
    t,
    x,
    u,
    x_ref,
    u_ref,
    *,
    iterates: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
    title: str = "Optimal trajectory",
    iterates_path=None,
    iterates_title: str = "Intermediate trajectories",
) -> pathlib.Path:
    """All 8 states and 2 inputs: optimal (x: [TT, 8], u: [TT-1, 2]) against the desired
    curve (x_ref, u_ref), with the trajectories of ``iterates`` {k: (X, U)} if given.

    ``iterates_path``: also write the chart with the iterates added there (titled
    ``iterates_title``); ``iterates`` then go only into that file.
    """
    chart, panels = _state_grid(title)
    t = np.asarray(t)
    for i, p in enumerate(panels):
        tt = t if i < 8 else t[:-1]
        ref = x_ref[:, i] if i < 8 else u_ref[:, i - 8]
        opt = x[:, i] if i < 8 else u[:, i - 8]
        p.line(tt, ref, color=_COLORS["ref"], lw=1.3, ls="--", label="desired")
        p.line(tt, opt, color=_COLORS["opt"], lw=1.6, label="optimal")
    panels[0].legend("upper left")
    if iterates_path is None:
        _add_iterates(panels, t, iterates)
        return chart.save(path)
    chart.save(path)
    _add_iterates(panels, t, iterates)
    chart.title = iterates_title
    chart.save(iterates_path)
    return pathlib.Path(path)


def _add_iterates(panels: list[Panel], t, iterates) -> None:
    """The trajectories {k: (X, U)} as dotted grey lines under the others."""
    items = sorted((iterates or {}).items())
    shades = np.linspace(0.74, 0.32, max(len(items), 1))  # light (first) to dark (last)
    for shade, (k, (Xk, Uk)) in zip(shades, items):
        grey = "#" + f"{round(255 * shade):02x}" * 3
        for i, p in enumerate(panels):
            data = Xk[:, i] if i < 8 else Uk[:, i - 8]
            tt = t if i < 8 else t[:-1]
            p.line(tt, data, color=grey, lw=1.0, ls=":", label=f"iteration {k}", zorder=1.5)


def plot_armijo(path, profiles: Sequence) -> pathlib.Path:
    """J(gamma) along the closed-loop update with the Armijo line J + c gamma dJ and the
    tangent J + gamma dJ, one panel per ``ArmijoProfile`` (first and last iterations)."""
    n = max(len(profiles), 1)
    chart = Chart((5.5 * n, 4.2), dpi=_DPI)
    panels = chart.grid(
        1, n, left=0.16 / n, right=1 - 0.02 / n, bottom=0.12, top=0.92, wspace=0.3, sharex=False
    )
    for p, prof in zip(panels, profiles):
        g = prof.gammas
        p.line(g, prof.costs, color=_COLORS["opt"], lw=1.8, label="J(γ)")
        p.line(
            g,
            prof.cost + prof.c * g * prof.dJ,
            color=_COLORS["ref"],
            ls="--",
            label=f"Armijo line (c = {prof.c:g})",
        )
        p.line(g, prof.cost + g * prof.dJ, color=_COLORS["bound"], ls=":", label="tangent")
        p.vline(
            prof.accepted, color=_COLORS["sys"], lw=1.0, label=f"accepted γ = {prof.accepted:.3g}"
        )
        lo, hi = float(np.min(prof.costs)), float(np.max(prof.costs))
        p.ylim = (lo - 0.1 * (hi - lo + 1e-12), hi + 0.1 * (hi - lo + 1e-12))
        p.title = f"Armijo, iteration {prof.k}"
        p.xlabel, p.ylabel = "step size γ", "cost J"
        p.legend("best")
    return chart.save(path)


def plot_convergence(path, log: Sequence, *, final_cost: float) -> pathlib.Path:
    """Semilog plots along the iterations: ||dU|| (the report's descent measure), -dJ,
    the cost J and J - J_final."""
    k = np.array([it.k for it in log], dtype=float)
    chart = Chart((11, 4.2), dpi=_DPI)
    left, right = chart.grid(
        1, 2, left=0.07, right=0.985, bottom=0.12, top=0.92, wspace=0.2, sharex=False
    )
    for p, title, ylabel in (
        (left, "Descent direction", "‖Δu‖ [N], −∇J·Δu"),
        (right, "Cost", "J, J − J*"),
    ):
        p.ylog, p.integer_x, p.title, p.xlabel, p.ylabel = True, True, title, "iteration", ylabel
    du = [max(it.du_norm, 1e-300) for it in log]
    left.line(k, du, color=_COLORS["opt"], marker="o", label="‖Δu‖")
    left.line(
        k,
        [max(-it.dJ, 1e-300) for it in log],
        color=_COLORS["ref"],
        ls="--",
        marker="s",
        label="−∇J·Δu",
    )
    cost = np.array([it.cost for it in log])
    right.line(k, cost, color=_COLORS["opt"], marker="o", label="J")
    gap = cost - final_cost
    keep = gap > 0
    if np.any(keep):
        right.line(k[keep], gap[keep], color=_COLORS["ref"], ls="--", marker="s", label="J − J*")
    left.legend("upper right", size=10)
    right.legend("upper right", size=10)
    return chart.save(path)


def plot_tracking(path, t, x, u, x_opt, u_opt, *, title: str) -> pathlib.Path:
    """Closed-loop states and inputs (x: [N, 8], u: [N-1, 2]) against the optimal ones."""
    chart, panels = _state_grid(title)
    t = np.asarray(t)
    for i, p in enumerate(panels):
        is_state = i < 8
        col = i if is_state else i - 8
        tt = t if is_state else t[:-1]
        opt = x_opt[:, col] if is_state else u_opt[:, col]
        flown = x[:, col] if is_state else u[:, col]
        p.line(tt, opt, color=_COLORS["opt"], ls="--", lw=1.3, label="optimal")
        p.line(tt, flown, color=_COLORS["sys"], lw=1.4, label="closed loop")
    panels[0].legend("upper left")
    return chart.save(path)


# matplotlib's default colour cycle ("tab10"), for runs that have no colour of their own
_CYCLE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf")  # fmt: skip


def plot_tracking_errors(path, t, errors: Mapping[str, np.ndarray], *, title: str) -> pathlib.Path:
    """Tracking errors x - x_opt [N, 8] of several runs (label -> array), one panel per
    state; the absolute position error on a log scale in an extra panel."""
    chart = Chart((12, 9), title=title, dpi=_DPI)
    panels = chart.grid(
        3, 3, left=0.075, right=0.985, bottom=0.06, top=0.955, hspace=0.12, wspace=0.3
    )
    t = np.asarray(t)
    for (label, err), color in zip(errors.items(), itertools.cycle(_CYCLE)):
        n = len(err)
        for i in range(8):
            panels[i].line(t[:n], err[:, i], color=color, lw=1.2, label=label)
        position = np.maximum(np.hypot(err[:, 0], err[:, 1]), 1e-12)
        panels[8].line(t[:n], position, color=color, lw=1.2)
    for i in range(8):
        panels[i].ylabel = f"error {_LABELS[STATE_NAMES[i]]} [{STATE_UNITS[i]}]"
    panels[8].ylog, panels[8].ylabel = True, "position error [m]"
    panels[0].legend("upper right", size=7)
    for p in panels[-3:]:
        p.xlabel = "t [s]"
    return chart.save(path)


def plot_inputs(
    path,
    t,
    u,
    u_opt,
    *,
    lower=None,
    upper=None,
    rotor_max=None,
    u_cmd=None,
    title: str,
) -> pathlib.Path:
    """Inputs u: [N-1, 2] against u_opt with the bounds (lower, upper: [2]) if given; with
    ``rotor_max`` [N] two more panels show the rotor thrusts Fl, Fr against their limits
    [0, rotor_max], with what the controller asked for (``u_cmd`` [N-1, 2]) if it differs."""
    from quadmj.rotors import to_rotors

    rows = 4 if rotor_max is not None else 2
    chart = Chart((9, 2.75 * rows), title=title, dpi=_DPI)
    panels = chart.grid(rows, 1, left=0.09, right=0.985, bottom=0.05, top=0.955, hspace=0.16)
    tt = np.asarray(t)[: len(u)]
    if rotor_max is not None:
        f, f_opt = to_rotors(u), to_rotors(u_opt[: len(u)])
        f_cmd = to_rotors(u_cmd) if u_cmd is not None else None
        for j, p in enumerate(panels[2:]):
            p.line(tt, f_opt[:, j], color=_COLORS["opt"], ls="--", lw=1.2, label="optimal")
            if f_cmd is not None and np.nanmax(np.abs(f_cmd - f), initial=0.0) > 1e-9:
                p.line(tt, f_cmd[:, j], color=_COLORS["bound"], lw=0.8, alpha=0.7,
                       label="asked (before the limits)")  # fmt: skip
            p.line(tt, f[:, j], color=_COLORS["sys"], lw=1.3, label="applied")
            for level in (0.0, rotor_max):
                p.hline(level, color=_COLORS["bound"], ls=":", lw=1.2)
            p.ylabel = f"{('Fl', 'Fr')[j]} [N]"
            p.legend("upper right")
        panels[2].title = f"rotor thrusts, limits [0, {rotor_max:.3f}] N"
    for j, p in enumerate(panels[:2]):
        p.line(tt, u_opt[: len(u), j], color=_COLORS["opt"], ls="--", lw=1.2, label="optimal")
        p.line(tt, u[:, j], color=_COLORS["sys"], lw=1.3, label="applied")
        lo, hi = float(np.min(u[:, j], initial=np.inf)), float(np.max(u[:, j], initial=-np.inf))
        span = max(hi - lo, 1e-6)
        far = []
        for bound in (lower, upper):
            if bound is None or not np.isfinite(bound[j]):
                continue
            if lo - 3 * span <= bound[j] <= hi + 3 * span:  # near the data: draw it
                p.hline(bound[j], color=_COLORS["bound"], ls=":", lw=1.2)
            else:
                far.append(f"{bound[j]:g}")
        if far:  # a bound far off the data would flatten the curves: say it instead
            text = f"bounds {', '.join(far)} {INPUT_UNITS[j]} (off scale)"
            p.note(0.01, 0.95, text, color=_COLORS["bound"])
        p.ylabel = f"{_LABELS[INPUT_NAMES[j]]} [{INPUT_UNITS[j]}]"
    panels[0].legend("upper right")
    panels[-1].xlabel = "t [s]"
    return chart.save(path)


def plot_estimation(path, t, x, x_est, est_std, *, title: str) -> pathlib.Path:
    """Output feedback: true states x [N, 8] against the estimates x_est [N, 8] with their
    +-2 sigma band (est_std [N, 8]), and the estimation errors below each state."""
    fig = _figure(
        (11, 14), title, left=0.08, right=0.985, bottom=0.04, top=0.965, hspace=0.15, wspace=0.22
    )
    axes = fig.subplots(8, 2, sharex=True, height_ratios=[2, 1] * 4)
    t = np.asarray(t)
    for i in range(8):
        ax = axes[2 * (i // 2), i % 2]
        ex = axes[2 * (i // 2) + 1, i % 2]
        _line(ax, t, x[:, i], color=_COLORS["sys"], lw=1.4, label="true")
        _line(ax, t, x_est[:, i], color=_COLORS["opt"], ls="--", lw=1.2, label="estimate")
        err = x_est[:, i] - x[:, i]
        _line(ex, t, err, color=_COLORS["ref"], lw=1.0, label="error")
        if est_std is not None and np.any(np.isfinite(est_std[:, i])):
            band = 2.0 * est_std[:, i]
            ex.fill_between(
                t, -band, band, color=_COLORS["bound"], alpha=0.3, lw=0, label="2 sigma"
            )
            late = np.isfinite(band) & (t >= t[-1] * 0.2)
            if late.any():  # the start's large sigma would flatten the rest
                lim = 3.0 * max(np.nanmax(band[late]), np.nanmax(np.abs(err[late])))
                ex.set_ylim(-lim, lim)
        _label(ax, i)
        ex.set_ylabel("error")
        _ticks(ex)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)
