"""The MPC's timing as a PNG: the time of each step's QP against the budget and the period.

``plot_solve_times(path, runs, dt=)``: for each run (label -> ``MPCStats`` or the
mapping ``ClosedLoop.controller_stats``), the QP time per step (update + solve, wall
clock, log scale) with the solver's own solve time, the budget and the control period as
horizontal lines, and the steps that fell back marked.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Mapping

import numpy as np

from quadmj.errors import InputError
from quadmj.plots import _figure, _save

__all__ = ["plot_solve_times"]


def plot_solve_times(
    path: str | os.PathLike, runs: Mapping[str, Mapping], *, dt: float, title: str = ""
) -> pathlib.Path:
    """One panel per run: qp_time_ms and solve_time_ms per step [ms] vs t [s], with
    budget_ms and period_ms; markers where the QP overran its budget or failed."""
    if not runs:
        raise InputError("plot_solve_times needs at least one run")
    for label, st in runs.items():
        if "qp_time_ms" not in st:
            raise InputError(f"run {label!r} has no MPC timing (qp_time_ms): not an MPC run?")
    height = 2.6 * len(runs) + 0.6
    fig = _figure(
        (9, height), title or None, left=0.09, right=0.98, bottom=0.5 / height,
        top=1 - 0.45 / height, hspace=0.55,
    )  # fmt: skip
    axes = fig.subplots(len(runs), 1, squeeze=False)
    for ax, (label, st) in zip(axes[:, 0], runs.items()):
        qp = np.asarray(st["qp_time_ms"], float)
        solve = np.asarray(st["solve_time_ms"], float)
        t = np.arange(len(qp)) * dt
        ax.semilogy(t, qp, lw=0.6, color="#1f5fbf", label="QP step (update + solve)")
        ax.semilogy(t, solve, lw=0.6, color="#2ca02c", alpha=0.8, label="solver's own solve")
        ax.axhline(st["budget_ms"], color="#ff7f0e", ls="--", lw=1.2, label="budget")
        ax.axhline(st["period_ms"], color="#d62728", ls="-", lw=1.2, label="control period")
        late = qp > st["budget_ms"]
        failed = np.zeros(len(qp), dtype=bool)
        for k, _ in st["failures"]:
            if 0 <= int(k) < len(failed):
                failed[int(k)] = True
        if np.any(late | failed):
            ax.plot(t[late | failed], qp[late | failed], "x", color="#d62728", ms=4,
                    label=f"fell back ({int(np.sum(late | failed))})")  # fmt: skip
        p50, p99 = np.percentile(qp, [50, 99])
        ax.set_title(
            f"{label}: QP p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {qp.max():.2f} ms; "
            f"{st['deadline_misses']} deadline misses",
            fontsize=9,
        )
        ax.set_ylabel("time [ms]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)
