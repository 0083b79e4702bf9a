"""Whole jobs with their output files: what each CLI command calls, one function each.

``optimize(task, out_dir)`` writes

  trajectory.npz   t [TT] s; x [TT, 8] optimal states; u [TT-1, 2] optimal inputs;
                   x_ref [TT, 8], u_ref [TT-1, 2] the desired curve; x0 [8]; dt [] s;
                   Q [8, 8], R [2, 2], QT [8, 8]; cost []; cost_history [iterations+1];
                   K [TT-1, 2, 8] the Newton feedback gains at the returned iterate;
                   du_norm_history, dJ_history, grad_norm_history [per direction computed];
                   step_history [per direction, 0 where no step was taken]
  summary.json     task, cost, iterations, status, message, solve_time_s, the settings,
                   and the per-iteration log
  trajectory.png, iterations.png, armijo.png, convergence.png   (``plots=True``)

Every file is written atomically (``quadmj.io``).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any

import numpy as np

from quadmj.io import ensure_dir, save_json, save_npz
from quadmj.newton import NewtonResult, solve
from quadmj.tasks import Problem, Task

__all__ = ["OptimizeRun", "optimize", "progress_bar"]


def progress_bar(enabled: bool, **kwargs):
    """A tqdm bar (to stderr) when ``enabled``, else a no-op with the same methods."""
    if enabled:
        from tqdm import tqdm

        return tqdm(leave=False, dynamic_ncols=True, **kwargs)
    return _NoBar()


class _NoBar:
    def update(self, *_args, **_kwargs) -> None: ...

    def set_postfix_str(self, *_args, **_kwargs) -> None: ...

    def close(self) -> None: ...

    def __enter__(self):
        return self

    def __exit__(self, *_exc) -> None: ...


@dataclasses.dataclass(frozen=True)
class OptimizeRun:
    """An optimization and where its files are. ``files``: name -> path."""

    task: Task
    problem: Problem
    result: NewtonResult
    files: dict[str, pathlib.Path]

    def summary(self) -> dict[str, Any]:
        res = self.result
        return {
            "task": self.task.name,
            "reference": self.task.reference,
            "cost": res.cost,
            "iterations": res.iterations,
            "status": res.status.value,
            "message": res.message,
            "solve_time_s": res.solve_time_s,
            "TT": self.task.TT,
            "dt": self.task.dt,
            "method": res.options.method,
            "armijo_c": res.options.armijo_c,
            "settings": self.task.to_dict(),
            "log": [
                {
                    "k": it.k,
                    "cost": it.cost,
                    "grad_norm": it.grad_norm,
                    "dJ": it.dJ,
                    "du_norm": it.du_norm,
                    "step": it.step,
                    "armijo_trials": len(it.trials),
                    "curvature": it.curvature,
                    "time_s": it.time_s,
                }
                for it in res.log
            ],
            "files": {k: str(v) for k, v in self.files.items()},
        }


def solve_task(task: Task, *, progress: bool = False) -> tuple[Problem, NewtonResult]:
    """Build the task's problem and run Newton on it (with an optional progress bar)."""
    problem = task.problem()
    bar = progress_bar(progress, desc=f"optimize task {task.name}", unit="it")

    def on_iteration(it) -> None:
        bar.update(1)
        bar.set_postfix_str(f"J={it.cost:.6g} -dJ/J={-it.dJ / max(it.cost, 1e-300):.1e}")

    try:
        result = solve(
            problem.model, problem.cost, problem.x0, problem.U0, task.newton, callback=on_iteration
        )
    finally:
        bar.close()
    return problem, result


def optimize(
    task: Task,
    out_dir: str | os.PathLike | None,
    *,
    plots: bool = True,
    progress: bool = False,
) -> OptimizeRun:
    """Solve ``task`` and write its files to ``out_dir`` (None: write nothing)."""
    if plots and out_dir is not None:
        wanted = set(task.newton.store_iterates) if task.newton.store_iterates != "all" else None
        changes = {}
        if wanted is not None and not wanted:
            changes["store_iterates"] = (0, 1, 2)
        if task.newton.armijo_samples == 0:
            changes["armijo_samples"] = 41
        if changes:
            task = dataclasses.replace(task, newton=task.newton.replace(**changes))
    if out_dir is not None:
        out = ensure_dir(out_dir)
    problem, result = solve_task(task, progress=progress)
    files: dict[str, pathlib.Path] = {}
    run = OptimizeRun(task, problem, result, files)
    if out_dir is None:
        return run
    files["trajectory"] = save_npz(out / "trajectory.npz", trajectory_arrays(problem, result))
    if plots:
        files.update(write_optimize_plots(out, problem, result))
    files["summary"] = out / "summary.json"
    save_json(files["summary"], run.summary())
    return run


def trajectory_arrays(problem: Problem, result: NewtonResult) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz`` (see the module docstring)."""
    log = result.log
    return {
        "t": problem.reference.t,
        "x": result.x,
        "u": result.u,
        "x_ref": problem.reference.x,
        "u_ref": problem.reference.u,
        "x0": problem.x0,
        "dt": np.float64(problem.task.dt),
        "Q": problem.cost.Q,
        "R": problem.cost.R,
        "QT": problem.cost.QT,
        "cost": np.float64(result.cost),
        "cost_history": result.cost_history,
        "K": result.K if result.K is not None else np.full((len(result.u), 2, 8), np.nan),
        "du_norm_history": np.array([it.du_norm for it in log]),
        "dJ_history": np.array([it.dJ for it in log]),
        "grad_norm_history": np.array([it.grad_norm for it in log]),
        "step_history": np.array([it.step for it in log]),
        "status": np.array(result.status.value),
        "task": np.array(problem.task.name),
    }


def write_optimize_plots(out: pathlib.Path, problem: Problem, result: NewtonResult):
    """The chapter-3 plots of one optimization; returns name -> path."""
    from quadmj import plots

    ref, name = problem.reference, problem.task.name
    files = {
        "trajectory_plot": plots.plot_trajectory(
            out / "trajectory.png",
            ref.t,
            result.x,
            result.u,
            ref.x,
            ref.u,
            title=f"Task {name}: optimal trajectory (J* = {result.cost:.6f})",
        )
    }
    if result.iterates:
        files["iterations_plot"] = plots.plot_trajectory(
            out / "iterations.png",
            ref.t,
            result.x,
            result.u,
            ref.x,
            ref.u,
            iterates=result.iterates,
            title=f"Task {name}: intermediate trajectories",
        )
    if result.armijo_profiles:
        files["armijo_plot"] = plots.plot_armijo(out / "armijo.png", result.armijo_profiles)
    files["convergence_plot"] = plots.plot_convergence(
        out / "convergence.png", result.log, final_cost=result.cost
    )
    return files
