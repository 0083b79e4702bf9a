"""The report's plots as PNG files (matplotlib, Agg backend, written atomically).

Trajectory generation (chapter 3): ``plot_trajectory`` (optimal vs desired, all states and
inputs; optionally intermediate iterates), ``plot_armijo`` (cost along the step size with
the sufficient-decrease line), ``plot_convergence`` (descent-direction norm and cost along
the iterations, semilog). Tracking (chapter 4): ``plot_tracking`` (closed loop vs optimal),
``plot_tracking_errors`` (errors for several initial conditions), ``plot_inputs`` (inputs
with their bounds).
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np

from quadmj.io import atomic_path
from quadmj.model import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

__all__ = [
    "plot_armijo",
    "plot_convergence",
    "plot_inputs",
    "plot_tracking",
    "plot_tracking_errors",
    "plot_trajectory",
]

_LABELS = {
    "xp": r"$x_p$",
    "yp": r"$y_p$",
    "alpha": r"$\alpha$",
    "theta": r"$\theta$",
    "vx": r"$v_x$",
    "vy": r"$v_y$",
    "w_alpha": r"$\omega_\alpha$",
    "w_theta": r"$\omega_\theta$",
    "Fs": r"$F_s$",
    "Fd": r"$F_d$",
}
_COLORS = {"opt": "#1f5fbf", "ref": "#d62728", "sys": "#2ca02c", "bound": "#7f7f7f"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path)
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    _pyplot().close(fig)
    return path


def _grid(plt, title: str):
    fig, axes = plt.subplots(5, 2, figsize=(11, 11), sharex=True, constrained_layout=True)
    fig.suptitle(title)
    return fig, axes.ravel()


def _label(ax, i: int) -> None:
    names = STATE_NAMES + INPUT_NAMES
    units = STATE_UNITS + INPUT_UNITS
    ax.set_ylabel(f"{_LABELS[names[i]]} [{units[i]}]")
    ax.grid(alpha=0.3)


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
) -> pathlib.Path:
    """All 8 states and 2 inputs: optimal (x: [TT, 8], u: [TT-1, 2]) against the desired
    curve (x_ref, u_ref), with the trajectories of ``iterates`` {k: (X, U)} if given."""
    plt = _pyplot()
    fig, axes = _grid(plt, title)
    t = np.asarray(t)
    shades = plt.cm.Greys(np.linspace(0.35, 0.75, max(len(iterates or {}), 1)))
    for i, ax in enumerate(axes):
        is_state = i < 8
        tt = t if is_state else t[:-1]
        col = i if is_state else i - 8
        for shade, (k, (Xk, Uk)) in zip(shades, sorted((iterates or {}).items())):
            data = Xk[:, col] if is_state else Uk[:, col]
            ax.plot(tt, data, color=shade, lw=1.0, ls=":", label=f"iteration {k}")
        ref = x_ref[:, col] if is_state else u_ref[:, col]
        opt = x[:, col] if is_state else u[:, col]
        ax.plot(tt, ref, color=_COLORS["ref"], lw=1.3, ls="--", label="desired")
        ax.plot(tt, opt, color=_COLORS["opt"], lw=1.6, label="optimal")
        _label(ax, i)
    axes[0].legend(loc="best", fontsize=8)
    for ax in axes[-2:]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


def plot_armijo(path, profiles: Sequence) -> pathlib.Path:
    """J(gamma) along the closed-loop update with the Armijo line J + c gamma dJ and the
    tangent J + gamma dJ, one panel per ``ArmijoProfile`` (first and last iterations)."""
    plt = _pyplot()
    n = max(len(profiles), 1)
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4.2), constrained_layout=True, squeeze=False)
    for ax, prof in zip(axes[0], profiles):
        g = prof.gammas
        ax.plot(g, prof.costs, color=_COLORS["opt"], lw=1.8, label=r"$J(\gamma)$")
        ax.plot(
            g,
            prof.cost + prof.c * g * prof.dJ,
            color=_COLORS["ref"],
            ls="--",
            label=f"Armijo line (c = {prof.c:g})",
        )
        ax.plot(g, prof.cost + g * prof.dJ, color=_COLORS["bound"], ls=":", label="tangent")
        ax.axvline(
            prof.accepted,
            color=_COLORS["sys"],
            lw=1,
            label=f"accepted $\\gamma$ = {prof.accepted:.3g}",
        )
        lo, hi = np.min(prof.costs), np.max(prof.costs)
        ax.set_ylim(lo - 0.1 * (hi - lo + 1e-12), hi + 0.1 * (hi - lo + 1e-12))
        ax.set_title(f"Armijo, iteration {prof.k}")
        ax.set_xlabel(r"step size $\gamma$")
        ax.set_ylabel("cost J")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_convergence(path, log: Sequence, *, final_cost: float) -> pathlib.Path:
    """Semilog plots along the iterations: ||dU|| (the report's descent measure), -dJ,
    the cost J and J - J_final."""
    plt = _pyplot()
    k = np.array([it.k for it in log])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    ax = axes[0]
    ax.semilogy(
        k,
        [max(it.du_norm, 1e-300) for it in log],
        "o-",
        color=_COLORS["opt"],
        label=r"$\|\Delta u\|$",
    )
    ax.semilogy(
        k,
        [max(-it.dJ, 1e-300) for it in log],
        "s--",
        color=_COLORS["ref"],
        label=r"$-\nabla J^\top \Delta u$",
    )
    ax.set_title("Descent direction")
    ax.set_xlabel("iteration")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax = axes[1]
    cost = np.array([it.cost for it in log])
    ax.semilogy(k, cost, "o-", color=_COLORS["opt"], label="J")
    gap = cost - final_cost
    keep = gap > 0
    if np.any(keep):
        ax.semilogy(k[keep], gap[keep], "s--", color=_COLORS["ref"], label=r"$J - J^*$")
    ax.set_title("Cost")
    ax.set_xlabel("iteration")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    for a in axes:
        a.xaxis.get_major_locator().set_params(integer=True)
    return _save(fig, path)


def plot_tracking(path, t, x, u, x_opt, u_opt, *, title: str) -> pathlib.Path:
    """Closed-loop states and inputs (x: [N, 8], u: [N-1, 2]) against the optimal ones."""
    plt = _pyplot()
    fig, axes = _grid(plt, title)
    t = np.asarray(t)
    for i, ax in enumerate(axes):
        is_state = i < 8
        col = i if is_state else i - 8
        tt = t if is_state else t[:-1]
        ax.plot(
            tt,
            x_opt[:, col] if is_state else u_opt[:, col],
            color=_COLORS["opt"],
            ls="--",
            lw=1.3,
            label="optimal",
        )
        ax.plot(
            tt,
            x[:, col] if is_state else u[:, col],
            color=_COLORS["sys"],
            lw=1.4,
            label="closed loop",
        )
        _label(ax, i)
    axes[0].legend(fontsize=8)
    for ax in axes[-2:]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


def plot_tracking_errors(path, t, errors: Mapping[str, np.ndarray], *, title: str) -> pathlib.Path:
    """Tracking errors x - x_opt [N, 8] of several runs (label -> array), one panel per
    state; the absolute position error on a log scale in an extra panel."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 3, figsize=(12, 9), sharex=True, constrained_layout=True)
    fig.suptitle(title)
    axes = axes.ravel()
    t = np.asarray(t)
    for label, err in errors.items():
        n = len(err)
        for i in range(8):
            axes[i].plot(t[:n], err[:, i], lw=1.2, label=label)
        axes[8].semilogy(
            t[:n], np.maximum(np.hypot(err[:, 0], err[:, 1]), 1e-12), lw=1.2, label=label
        )
    for i in range(8):
        axes[i].set_ylabel(f"error {_LABELS[STATE_NAMES[i]]} [{STATE_UNITS[i]}]")
        axes[i].grid(alpha=0.3)
    axes[8].set_ylabel("position error [m]")
    axes[8].grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    for ax in axes[-3:]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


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

    plt = _pyplot()
    rows = 4 if rotor_max is not None else 2
    fig, axes = plt.subplots(
        rows, 1, figsize=(9, 2.75 * rows), sharex=True, constrained_layout=True
    )
    fig.suptitle(title)
    tt = np.asarray(t)[: len(u)]
    if rotor_max is not None:
        f, f_opt = to_rotors(u), to_rotors(u_opt[: len(u)])
        f_cmd = to_rotors(u_cmd) if u_cmd is not None else None
        for j, ax in enumerate(axes[2:]):
            ax.plot(tt, f_opt[:, j], color=_COLORS["opt"], ls="--", lw=1.2, label="optimal")
            if f_cmd is not None and np.nanmax(np.abs(f_cmd - f), initial=0.0) > 1e-9:
                ax.plot(tt, f_cmd[:, j], color=_COLORS["bound"], lw=0.8, alpha=0.7,
                        label="asked (before the limits)")  # fmt: skip
            ax.plot(tt, f[:, j], color=_COLORS["sys"], lw=1.3, label="applied")
            for level in (0.0, rotor_max):
                ax.axhline(level, color=_COLORS["bound"], ls=":", lw=1.2)
            ax.set_ylabel(f"{('Fl', 'Fr')[j]} [N]")
            ax.legend(fontsize=8, loc="upper right")
        axes[2].set_title(f"rotor thrusts, limits [0, {rotor_max:.3f}] N", fontsize=9)
        axes = axes[:2]
    for j, ax in enumerate(axes):
        ax.plot(tt, u_opt[: len(u), j], color=_COLORS["opt"], ls="--", lw=1.2, label="optimal")
        ax.plot(tt, u[:, j], color=_COLORS["sys"], lw=1.3, label="applied")
        lo, hi = float(np.min(u[:, j], initial=np.inf)), float(np.max(u[:, j], initial=-np.inf))
        span = max(hi - lo, 1e-6)
        far = []
        for bound in (lower, upper):
            if bound is None or not np.isfinite(bound[j]):
                continue
            if lo - 3 * span <= bound[j] <= hi + 3 * span:  # near the data: draw it
                ax.axhline(bound[j], color=_COLORS["bound"], ls=":", lw=1.2)
            else:
                far.append(f"{bound[j]:g}")
        if far:  # a bound far off the data would flatten the curves: say it instead
            ax.text(
                0.01,
                0.95,
                f"bounds {', '.join(far)} {INPUT_UNITS[j]} (off scale)",
                transform=ax.transAxes,
                va="top",
                fontsize=8,
                color=_COLORS["bound"],
            )
        _label(ax, 8 + j)
    axes[0].legend(fontsize=8)
    fig.axes[-1].set_xlabel("t [s]")
    return _save(fig, path)
