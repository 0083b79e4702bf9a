"""Campaign reports, from the database rows: ``runs.csv``, ``summary.json`` and plots.

summary.json::

  {"runs": n, "scenarios": s, "complete": bool, "spec": {...}, "digest": "...",
   "controllers": {NAME: {"runs", "tracked", "offset", "diverged", "error",
                          "success_rate", "ci95": [lo, hi], "error_p50", "error_p90",
                          "worst_run_id"}}}

success_rate = tracked / runs (a run that raised counts as not tracked); ci95: the Wilson
score interval at 95 % (z = 1.959964). error_p50/p90: percentiles (no interpolation,
``numpy.quantile(method="inverted_cdf")``) of ``tail_error``, the largest position error
[m] over the verdict window, over the runs that did not raise (a diverged run counts as
inf, JSON null). worst_run_id: the worst verdict (diverged > offset > tracked), then the
largest tail_error, then the largest max_error.

Plots (``plots=True``, matplotlib Agg):
  verdicts_<A>_<B>.png  per controller, the scenarios over axes A and B coloured by verdict,
                        with the envelope boundary: the 0.5 level of the tracked share,
                        smoothed over the nearest scenarios (drawn only where it is found)
  errors_<A>_<B>.png    the same points coloured by log10 tail_error
  error_cdf.png         the empirical CDF of tail_error per controller, with the tolerance
  axis_<A>.png          tail_error against each varied axis, per controller
Pairs: every pair of varied axes, at most ``max_pairs`` (the first axes first).
"""

from __future__ import annotations

import csv
import itertools
import math
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from quadmj.io import atomic_path, save_json

__all__ = ["summarize", "wilson", "worst_run", "write_reports"]

VERDICTS = ("tracked", "offset", "diverged", "error")
_RANK = {"diverged": 3, "offset": 2, "tracked": 1, "error": 0}
_COLOURS = {"tracked": "#2a9d45", "offset": "#e69f00", "diverged": "#d1342f", "error": "#888888"}
Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n ((0, 1) when n = 0)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _tail(row: dict) -> float:
    """tail_error, inf for a diverged run (its error is unbounded) or a missing value."""
    v = row.get("tail_error")
    return math.inf if v is None or row["verdict"] == "diverged" else float(v)


def worst_run(rows: Sequence[dict]) -> dict | None:
    """The worst run of ``rows`` (see the module docstring); runs that raised only when
    nothing else is there."""
    candidates = [r for r in rows if r["verdict"] != "error"] or list(rows)
    if not candidates:
        return None
    return max(
        candidates,
        key=lambda r: (_RANK[r["verdict"]], _tail(r), r.get("max_error") or 0.0, r["run_id"]),
    )


def _quantile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    v = float(np.quantile(np.array(values), q, method="inverted_cdf"))
    return v if math.isfinite(v) else None


def summarize(spec, rows: Sequence[dict]) -> dict[str, Any]:
    """The summary.json of the rows (see the module docstring)."""
    controllers: dict[str, Any] = {}
    for c in spec.controllers:
        mine = [r for r in rows if r["controller"] == c]
        counts = {v: sum(r["verdict"] == v for r in mine) for v in VERDICTS}
        n = len(mine)
        errors = [_tail(r) for r in mine if r["verdict"] != "error"]
        worst = worst_run(mine)
        lo, hi = wilson(counts["tracked"], n)
        controllers[c] = {
            "runs": n,
            **counts,
            "success_rate": counts["tracked"] / n if n else None,
            "ci95": [lo, hi],
            "error_p50": _quantile(errors, 0.5),
            "error_p90": _quantile(errors, 0.9),
            "worst_run_id": worst["run_id"] if worst else None,
            "wall_s_p50": _quantile([r["wall_s"] for r in mine if r.get("wall_s")], 0.5),
        }
    return {
        "runs": len(rows),
        "scenarios": spec.n_scenarios,
        "complete": len(rows) == spec.n_runs,
        "digest": spec.digest,
        "description": spec.describe(),
        "error_metric": "tail_error: max position error [m] over the last tol_window s",
        "tol": spec.run.tol,
        "tol_window": spec.run.tol_window,
        "controllers": controllers,
        "spec": spec.to_dict(),
    }


def write_csv(path: pathlib.Path, rows: Sequence[dict], columns: Sequence[str]) -> pathlib.Path:
    with atomic_path(path, ".csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow(["|".join(r[c]) if c == "reasons" else r.get(c) for c in columns])
    return path


def write_reports(out: pathlib.Path, spec, rows: Sequence[dict], *, plots: bool = True,
                  max_pairs: int = 6) -> dict[str, pathlib.Path]:  # fmt: skip
    """runs.csv, summary.json and (``plots``) the figures into ``out``; name -> path."""
    from quadmj.campaign.store import FIXED_COLUMNS, RESULT_COLUMNS

    columns = [c for c, _ in FIXED_COLUMNS] + [a.name for a in spec.axes]
    columns += [c for c, _ in RESULT_COLUMNS if c != "scenario"]
    files = {"csv": write_csv(out / "runs.csv", rows, columns)}
    files["summary"] = save_json(out / "summary.json", summarize(spec, rows))
    if plots and rows:
        files.update(write_plots(out, spec, rows, max_pairs=max_pairs))
    return files


# -- plots ----------------------------------------------------------------------------------


def save_figure(fig, path: pathlib.Path) -> pathlib.Path:
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return path


def _axes_values(rows, name):
    return np.array([float(r[name]) for r in rows])


def _log_err(rows) -> np.ndarray:
    e = np.array([_tail(r) if r["verdict"] != "error" else np.nan for r in rows])
    with np.errstate(divide="ignore"):
        return np.log10(np.clip(e, 1e-6, 1e3))


def _boundary(ax, x, y, ok, xlim, ylim) -> bool:
    """Draw the 0.5 level of the tracked share (nearest-neighbour smoothing, in axes
    normalized to [0, 1]); True if a boundary was found inside the plot."""
    if ok.all() or (~ok).all() or len(ok) < 4:
        return False
    span = np.array([max(xlim[1] - xlim[0], 1e-12), max(ylim[1] - ylim[0], 1e-12)])
    pts = (np.c_[x, y] - [xlim[0], ylim[0]]) / span
    gx, gy = np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 1, 60))
    grid = np.c_[gx.ravel(), gy.ravel()]
    k = min(len(ok), max(3, round(math.sqrt(len(ok)))))
    d = np.linalg.norm(grid[:, None, :] - pts[None, :, :], axis=2)
    near = np.argsort(d, axis=1)[:, :k]
    share = ok[near].mean(axis=1).reshape(gx.shape)
    if share.min() >= 0.5 or share.max() <= 0.5:
        return False
    ax.contour(
        xlim[0] + gx * span[0], ylim[0] + gy * span[1], share, levels=[0.5],
        colors="k", linewidths=1.5, linestyles="--",
    )  # fmt: skip
    return True


def write_plots(out: pathlib.Path, spec, rows, *, max_pairs: int = 6) -> dict[str, pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: dict[str, pathlib.Path] = {}
    ctrls = list(spec.controllers)
    by = {c: [r for r in rows if r["controller"] == c] for c in ctrls}
    names = [a.name for a in spec.axes if len({r[a.name] for r in rows}) > 1]
    for a, b in list(itertools.combinations(names, 2))[:max_pairs]:
        xv, yv = _axes_values(rows, a), _axes_values(rows, b)
        pad = lambda v: (v.min() - 0.03 * np.ptp(v), v.max() + 0.03 * np.ptp(v))  # noqa: E731
        xlim, ylim = pad(xv), pad(yv)
        for kind in ("verdicts", "errors"):
            fig, axs = plt.subplots(
                1, len(ctrls), figsize=(4.6 * len(ctrls), 4.0), squeeze=False, sharey=True
            )
            for ax, c in zip(axs[0], ctrls):
                mine = by[c]
                x, y = _axes_values(mine, a), _axes_values(mine, b)
                if kind == "verdicts":
                    for v in VERDICTS:
                        sel = [r["verdict"] == v for r in mine]
                        if any(sel):
                            ax.scatter(x[sel], y[sel], s=22, c=_COLOURS[v], label=v)
                    ok = np.array([r["verdict"] == "tracked" for r in mine])
                    found = _boundary(ax, x, y, ok, xlim, ylim)
                    ax.set_title(
                        f"{c}: {ok.mean():.0%} tracked" + (", boundary --" if found else "")
                    )
                    ax.legend(fontsize=7, loc="best")
                else:
                    sc = ax.scatter(x, y, s=22, c=_log_err(mine), cmap="viridis", vmin=-4, vmax=0)
                    ax.set_title(f"{c}: log10 tail error [m]")
                    fig.colorbar(sc, ax=ax)
                ax.set_xlim(xlim)
                ax.set_ylim(ylim)
                ax.set_xlabel(a)
                ax.grid(alpha=0.3)
            axs[0][0].set_ylabel(b)
            fig.suptitle(f"Task {spec.task}: {kind} over {a} and {b}")
            files[f"{kind}_{a}_{b}"] = save_figure(fig, out / f"{kind}_{a}_{b}.png")
            plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for c in ctrls:
        e = np.sort([_tail(r) for r in by[c] if r["verdict"] != "error"])
        if len(e):
            ax.step(np.clip(e, 1e-6, 1e3), np.arange(1, len(e) + 1) / len(by[c]), where="post",
                    label=c)  # fmt: skip
    ax.axvline(spec.run.tol, color="k", ls=":", label=f"tol {spec.run.tol:g} m")
    ax.set_xscale("log")
    ax.set_xlabel(f"max position error over the last {spec.run.tol_window:g} s [m] (diverged: 1e3)")
    ax.set_ylabel("share of runs")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title(f"Task {spec.task}: error CDF ({spec.n_scenarios} scenarios)")
    files["error_cdf"] = save_figure(fig, out / "error_cdf.png")
    plt.close(fig)
    for a in names:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for c, marker in zip(ctrls, "os^v"):
            mine = by[c]
            ax.scatter(_axes_values(mine, a), 10 ** _log_err(mine), s=16, marker=marker, label=c)
        ax.axhline(spec.run.tol, color="k", ls=":", label="tol")
        ax.set_yscale("log")
        ax.set_xlabel(a)
        ax.set_ylabel("tail error [m]")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        ax.set_title(f"Task {spec.task}: error against {a}")
        files[f"axis_{a}"] = save_figure(fig, out / f"axis_{a}.png")
        plt.close(fig)
    return files
