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

``track(task, settings, out_dir)`` optimizes the task, designs the tracking controller on
the analytic model, runs it closed loop on the plant and writes

  closed_loop.npz  t [N+1] s; x [N+1, 8] true states; u [N, 2] applied inputs; x_meas
                   [N+1, 8] measured states; x_opt [N+1, 8], u_opt [N, 2] the optimal
                   trajectory tracked; x_ref [N+1, 8], u_ref [N, 2] the desired curve;
                   dt []; controller, plant, status, task (strings); mismatch (JSON of
                   the plant's ``Mismatch``) and model_path (the MJCF, '' for the shipped
                   twin), so that ``quadmj render`` films the same model; ic_labels [n],
                   ic_errors [n, N+1, 8] the errors x - x* of the extra initial conditions;
                   with sensors: y [N+1, m] measurements, sensor_channels [m], sensor_set,
                   estimator, x_est [N+1, 8] estimates (what the controller read),
                   est_std [N+1, 8] their standard deviations, nis [N+1]
  summary.json     controller, plant, status, final_error, max_error, rms_error [m]
                   (position error), the other metrics (``quadmj.metrics``), for MPC
                   solve_time_ms {p50, p99, max} and OSQP iterations, the scenario, the
                   optimization's cost and time, and every initial condition's metrics
  tracking.png, tracking_errors.png, inputs.png   (``plots=True``)
  estimation.png   with sensors (``Scenario.sensors``): true vs estimated states
  the video (``video=``, see ``quadmj.render``)

Every file is written atomically (``quadmj.io``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys
from typing import Any

import numpy as np

from quadmj.io import ensure_dir, save_json, save_npz
from quadmj.newton import NewtonResult, solve
from quadmj.tasks import Problem, Task

__all__ = ["OptimizeRun", "TrackRun", "TrackSettings", "optimize", "progress_bar", "track"]


def progress_bar(enabled: bool, **kwargs):
    """A tqdm bar (to stderr) when ``enabled``, else a no-op with the same methods."""
    if enabled:
        from tqdm import tqdm

        return tqdm(leave=False, dynamic_ncols=True, **kwargs)
    return _NoBar()


def bar_callback(bar):
    """A ``progress(k, total)`` callback that moves ``bar`` to k of total."""

    def tick(k: int, total: int) -> None:
        bar.total = total
        bar.update(k - bar.n)

    return tick


class _NoBar:
    n = 0
    total = None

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

    def rotor_limits(self) -> dict[str, Any]:
        """The optimum's rotor thrusts against [0, F_max] (``quadmj.rotors.limit_margin``)."""
        from quadmj.rotors import limit_margin

        return limit_margin(self.result.u, self.task.params.rotor_max)

    def summary(self) -> dict[str, Any]:
        res = self.result
        from quadmj.outputs import IDENTITY_KEY, run_identity

        return {
            IDENTITY_KEY: run_identity("optimize", self.task),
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
            "rotor_limits": self.rotor_limits(),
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
    force: bool = False,
) -> OptimizeRun:
    """Solve ``task`` and write its files to ``out_dir`` (None: write nothing). A folder
    holding another run is refused (``quadmj.outputs.claim``) unless ``force``."""
    from quadmj.outputs import claim, run_identity

    if out_dir is not None:
        claim(
            out_dir,
            run_identity("optimize", task),
            force=force,
            legacy={"settings": task.to_dict()},
        )
    if plots and out_dir is not None:
        wanted = set(task.newton.store_iterates) if task.newton.store_iterates != "all" else None
        changes = {}
        if wanted is not None and not wanted:
            changes["store_iterates"] = (0, 1, 2)
        if task.newton.armijo_samples == 0:
            changes["armijo_samples"] = 41
        if changes:
            task = dataclasses.replace(task, newton=task.newton.replace(**changes))
    problem, result = solve_task(task, progress=progress)
    files: dict[str, pathlib.Path] = {}
    run = OptimizeRun(task, problem, result, files)
    if out_dir is None:
        return run
    out = ensure_dir(out_dir)  # only now: nothing is created for a run that never starts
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
            iterates=result.iterates,
            iterates_path=out / "iterations.png" if result.iterates else None,
            iterates_title=f"Task {name}: intermediate trajectories",
        )
    }
    if result.iterates:
        files["iterations_plot"] = out / "iterations.png"
    if result.armijo_profiles:
        files["armijo_plot"] = plots.plot_armijo(out / "armijo.png", result.armijo_profiles)
    files["convergence_plot"] = plots.plot_convergence(
        out / "convergence.png", result.log, final_cost=result.cost
    )
    return files


# -- tracking ------------------------------------------------------------------------------

CONTROLLERS = ("lqr", "mpc")
PLANTS = ("mujoco", "model")
DEFAULT_ICS = (
    {"theta": 0.1},
    {"alpha": -0.3, "theta": -0.2},
    {"xp": 0.1, "yp": -0.05, "vx": 0.3},
)


@dataclasses.dataclass(frozen=True)
class TrackSettings:
    """How ``track`` runs.

    controller: lqr | mpc. plant: mujoco | model. model_path: MJCF for the MuJoCo plant
    (default: the shipped twin, set to the task's parameters). scenario:
    ``quadmj.sim.Scenario``. rotor_limits: each rotor's thrust in [0, F_max] in the plant
    (MuJoCo's ctrlrange) and in the controllers (False: the report's unlimited rotors).
    anti_windup: the LQR's conditional integration (``quadmj.tracking``). integral:
    integral action on the position error (Qi its weight, default that of
    ``TrackingWeights``). terminal: "dare" or "QT" (``quadmj.tracking``). mpc:
    ``MPCSettings``. ics: extra initial perturbations run for the tracking-error plot.
    duration: seconds to simulate (default: the whole optimal trajectory). tol [m],
    tol_window [s]: the verdict's criterion (``quadmj.verdict``).
    """

    controller: str = "lqr"
    plant: str = "mujoco"
    model_path: str | None = None
    scenario: Any = None
    rotor_limits: bool = True
    anti_windup: bool = True
    integral: bool = True
    Qi: tuple[float, float] | None = None
    terminal: str = "dare"
    mpc: Any = None
    ics: tuple = DEFAULT_ICS
    duration: float | None = None
    tol: float = 0.005
    tol_window: float = 5.0

    def __post_init__(self) -> None:
        from quadmj.errors import InputError
        from quadmj.mpc import MPCSettings
        from quadmj.sim import Scenario, parse_perturbation

        if self.controller not in CONTROLLERS:
            raise InputError(f"controller must be one of {CONTROLLERS}, got {self.controller!r}")
        if self.plant not in PLANTS:
            raise InputError(f"plant must be one of {PLANTS}, got {self.plant!r}")
        if self.plant == "model" and self.model_path is not None:
            raise InputError("--model FILE needs the MuJoCo plant (--plant mujoco)")
        if self.scenario is None:
            object.__setattr__(self, "scenario", Scenario())
        if self.mpc is None:
            object.__setattr__(self, "mpc", MPCSettings())
        object.__setattr__(self, "ics", tuple(parse_perturbation(ic) for ic in self.ics))
        if self.duration is not None and not (np.isfinite(self.duration) and self.duration > 0):
            raise InputError(f"duration must be a positive number of seconds, got {self.duration}")
        for name in ("tol", "tol_window"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Prepared:
    """What every closed-loop run of one (task, settings) shares, computed once: the
    optimal trajectory, the tracking design on the analytic model, the number of steps,
    the optimum's rotor-limit margin and the check of the plant's model. Picklable, so a
    campaign ships it to its workers."""

    task: Task
    settings: TrackSettings
    problem: Problem
    optimization: NewtonResult
    design: Any
    steps: int
    optimum_rotor_limits: dict
    model_check: dict
    timings: dict[str, float]


@dataclasses.dataclass(frozen=True)
class ScenarioResult:
    """One closed-loop run: the ``ClosedLoop``, its metrics and its ``Verdict``, and the
    plant's physical parameters."""

    closed_loop: Any
    metrics: dict
    verdict: Any
    plant: dict


@dataclasses.dataclass(frozen=True)
class TrackRun:
    """A tracking run: the preparation, the main closed loop, the extra initial
    conditions and the files."""

    prepared: Prepared
    result: ScenarioResult
    ic_runs: tuple  # of (perturbation, ScenarioResult)
    files: dict[str, pathlib.Path]
    timings: dict[str, float]

    # shortcuts
    @property
    def task(self) -> Task:
        return self.prepared.task

    @property
    def settings(self) -> TrackSettings:
        return self.prepared.settings

    @property
    def problem(self) -> Problem:
        return self.prepared.problem

    @property
    def optimization(self) -> NewtonResult:
        return self.prepared.optimization

    @property
    def design(self):
        return self.prepared.design

    @property
    def closed_loop(self):
        return self.result.closed_loop

    @property
    def metrics(self) -> dict:
        return self.result.metrics

    @property
    def verdict(self):
        return self.result.verdict

    @property
    def ok(self) -> bool:
        """The main run tracked (``quadmj.verdict``)."""
        return self.verdict.tracked

    def summary(self) -> dict[str, Any]:
        from quadmj.outputs import IDENTITY_KEY, run_identity

        m, v, cl, st = self.metrics, self.verdict, self.closed_loop, self.settings
        out = {
            IDENTITY_KEY: run_identity("track", self.task, st),
            "task": self.task.name,
            "controller": cl.controller,
            "plant": cl.plant,
            "verdict": v.verdict,
            "reasons": list(v.reasons),
            "status": cl.status,
            "message": cl.message,
            "final_error": m["final_error"],
            "max_error": m["max_error"],
            "rms_error": m["rms_error"],
            "tol": v.tol,
            "tol_window": v.window,
            "window_error": v.window_error,
            "window_rms": v.window_rms,
            "rotor_limits": st.rotor_limits,
            "rotor_max_thrust": v.rotor_max_thrust,
            "saturation_share": v.saturation_share,
            "max_limit_excess": v.max_limit_excess,
            "max_box_excess": v.max_box_excess,
            "swing_max": v.swing_max,
            "swing_residual": v.swing_residual,
            "feasible": v.feasible,
            "qp_failures": v.qp_failures,
            "deadline_misses": v.deadline_misses,
            "scenario": st.scenario.describe(),
            "perturbation": dict(st.scenario.perturb),
            "mismatch": dataclasses.asdict(st.scenario.mismatch),
            "disturbances": [dataclasses.asdict(d) for d in st.scenario.disturbances],
            "integral_action": st.integral,
            "anti_windup": st.anti_windup,
            "model_path": str(st.model_path or ""),
            "model_check": self.prepared.model_check,
            "plant_params": self.result.plant,
            "design_params": self.task.params.to_dict(),
            "optimal_cost": self.optimization.cost,
            "optimization_status": self.optimization.status.value,
            "optimum_rotor_limits": self.prepared.optimum_rotor_limits,
            "closed_loop_wall_time_s": cl.wall_time_s,
            "real_time_factor": float(cl.t[-1] / max(cl.wall_time_s, 1e-12)),
            "timings_s": self.timings,
            "metrics": m,
            "initial_conditions": [
                {
                    "perturbation": ic,
                    "status": r.closed_loop.status,
                    "verdict": r.verdict.verdict,
                    "reasons": list(r.verdict.reasons),
                    **_short_metrics(r.metrics),
                }
                for ic, r in self.ic_runs
            ],
            "files": {k: str(v) for k, v in self.files.items()},
        }
        if "estimation" in m:
            out["sensors"] = self.settings.scenario.sensors
            out["estimator"] = self.settings.scenario.estimator
            out["sensor_noise"] = self.settings.scenario.sensor_noise.to_dict()
            out["process_noise"] = self.settings.scenario.process_noise.to_dict()
            out["estimation"] = m["estimation"]
        if "solve_time_ms" in m:
            out["solve_time_ms"] = m["solve_time_ms"]
            out["osqp_iterations"] = m["osqp_iterations"]
        return out


def _short_metrics(m: dict) -> dict:
    return {k: m[k] for k in ("final_error", "max_error", "rms_error", "settling_time_s")}


def make_plant(settings: TrackSettings, *, dt: float, params, scenario=None, reuse=None):
    """The plant of ``settings`` facing ``scenario`` (default ``settings.scenario``): the
    MuJoCo twin set to ``params`` (or the MJCF file as it is) with the scenario's
    mismatch and disturbances, or the analytic model with the mismatch's parameters.
    ``reuse``: a finished MuJoCo plant whose model and data may be renumbered in place
    (``MujocoPlant(reuse=)``)."""
    from quadmj.errors import InputError
    from quadmj.sim import ModelPlant, MujocoPlant

    scenario = scenario or settings.scenario
    mm = scenario.mismatch
    if settings.plant == "mujoco":
        return MujocoPlant(
            dt=dt,
            model=settings.model_path,
            mismatch=mm,
            params=params,
            rotor_limits=settings.rotor_limits,
            disturbances=scenario.disturbances,
            reuse=reuse,
        )
    if mm.air_density or mm.actuator_lag or scenario.disturbances:
        raise InputError(
            "air, wind, actuator lag and force disturbances exist only in the MuJoCo plant "
            "(--plant mujoco)"
        )
    return ModelPlant(
        dt=dt,
        params=params.replace(
            m=params.m * mm.load_mass,
            L=params.L * mm.link_length,
            M=params.M * mm.drone_mass,
            J=params.J * mm.drone_inertia,
            l=params.l * mm.rotor_arm,
            F_max=params.rotor_max * mm.rotor_max,
        ),
        rotor_limits=settings.rotor_limits,
    )


def make_controller(settings: TrackSettings, design):
    """The controller of ``settings`` on ``design``; it knows the design's rotor limit
    (the nominal F_max: a controller does not know the plant's mismatch)."""
    from quadmj.mpc import MPCController
    from quadmj.tracking import LQRController

    if settings.controller == "mpc":
        return MPCController(design, settings.mpc)
    rotor_max = design.params.rotor_max if settings.rotor_limits else None
    return LQRController(design, rotor_max=rotor_max, anti_windup=settings.anti_windup)


def prepare(task: Task, settings: TrackSettings | None = None, *, progress: bool = False):
    """Optimize ``task`` and design its tracking controller (``Prepared``). Raises
    ``RunFailed`` when Newton does not converge."""
    import time

    from quadmj.rotors import limit_margin
    from quadmj.tracking import TrackingWeights, design_tracking

    settings = settings or TrackSettings()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    problem, opt = solve_task(task, progress=progress)
    timings["optimize"] = time.perf_counter() - t0
    if not opt.converged:
        raise RunFailed(f"the optimal trajectory was not found: {opt.message}")
    t0 = time.perf_counter()
    settings = _with_mpc_horizon(task, settings)
    weights = TrackingWeights.from_task(task, Qi=settings.Qi)
    design = design_tracking(
        opt.x,
        opt.u,
        weights=weights,
        dt=task.dt,
        params=task.params,
        integral=settings.integral,
        terminal=settings.terminal,
        pad=settings.mpc.horizon,
    )
    timings["design"] = time.perf_counter() - t0
    steps = len(opt.u)
    if settings.duration is not None:
        wanted = round(settings.duration / task.dt)
        if wanted > steps:
            print(
                f"quadmj: the trajectory lasts {steps * task.dt:g} s; simulating that, not "
                f"{settings.duration:g} s",
                file=sys.stderr,
            )
        steps = max(1, min(steps, wanted))
    t0 = time.perf_counter()
    check = _model_check(settings, task.params)
    timings["check_model"] = time.perf_counter() - t0
    return Prepared(
        task=task,
        settings=settings,
        problem=problem,
        optimization=opt,
        design=design,
        steps=steps,
        optimum_rotor_limits=limit_margin(opt.u, task.params.rotor_max),
        model_check=check,
        timings=timings,
    )


def _with_mpc_horizon(task: Task, settings: TrackSettings) -> TrackSettings:
    """``settings`` with the MPC horizon of ``task.tracking.horizon`` (the design is padded
    by it) and its ``terminal_scale`` (``MPCSettings.terminal_scale``: the MPC's terminal
    weight over the LQR cost-to-go; the LQR is unaffected). An explicit
    ``MPCSettings(horizon=...)`` that differs from the default (20) wins; both given and
    different: InputError."""
    from quadmj.errors import InputError
    from quadmj.mpc import MPCSettings
    from quadmj.tracking import TrackingConfig

    cfg = getattr(task, "tracking", None) or TrackingConfig()
    default = MPCSettings().horizon
    mine = settings.mpc.horizon
    if mine != default and cfg.horizon not in (default, mine):
        raise InputError(
            f"the MPC horizon is given twice: {mine} (--horizon / MPCSettings) and "
            f"{cfg.horizon} (tracking.horizon); give one"
        )
    horizon = mine if mine != default else cfg.horizon
    scale = (
        cfg.terminal_scale if settings.mpc.terminal_scale == 1.0 else settings.mpc.terminal_scale
    )
    if (horizon, scale) == (mine, settings.mpc.terminal_scale):
        return settings
    mpc = dataclasses.replace(settings.mpc, horizon=horizon, terminal_scale=scale)
    return dataclasses.replace(settings, mpc=mpc)


def _model_check(settings: TrackSettings, params) -> dict:
    """A quick ``check_model`` (accelerations, linearization, rotor limits) of the plant's
    model before any mismatch: the shipped twin set to ``params``, or the user's MJCF."""
    if settings.plant != "mujoco":
        return {"model": "analytic", "passed": True, "note": "the plant is the design model"}
    from quadmj.checkmodel import check_model
    from quadmj.variants import make_variant

    if settings.model_path is None:
        model = make_variant(None, params=params, rotor_limits=settings.rotor_limits)
        label = "shipped twin set to the design parameters"
    else:
        model, label = settings.model_path, str(settings.model_path)
    res = check_model(
        model,
        params=params,
        samples=200,
        rollouts=False,
        rotor_limits=settings.rotor_limits,
    )
    return {
        "model": label,
        "passed": res.passed,
        "accel_max_rel_error": res.accel_max_rel_error,
        "lin_order": res.lin_order,
        "rotor_range": [list(r) for r in res.rotor_range],
        "rotor_passed": res.rotor_passed,
    }


def simulate(prepared: Prepared, scenario=None, *, steps: int | None = None, progress=None):
    """One closed-loop run of ``scenario`` (default: the settings' own) on ``prepared``:
    a fresh plant and controller, the loop, its metrics and verdict (``ScenarioResult``).
    ``progress(k, total)`` is called as the loop advances."""
    from quadmj.estimation import make_output_feedback
    from quadmj.metrics import tracking_metrics
    from quadmj.sim import run_closed_loop
    from quadmj.verdict import judge

    st, task, opt = prepared.settings, prepared.task, prepared.optimization
    scenario = scenario or st.scenario
    try:  # the plant of a finished run in this process, renumbered (each run has its own)
        spare = _SPARE_PLANTS.pop()
    except IndexError:
        spare = None
    plant = make_plant(st, dt=task.dt, params=task.params, scenario=scenario, reuse=spare)
    controller = make_controller(st, prepared.design)
    cl = run_closed_loop(
        plant,
        controller,
        x0=scenario.initial_state(opt.x[0]),
        x_opt=opt.x,
        u_opt=opt.u,
        steps=prepared.steps if steps is None else steps,
        noise_std=scenario.noise_std,
        seed=scenario.seed,
        progress=progress,
        **make_output_feedback(scenario, dt=task.dt, params=task.params),
    )
    box = dict(x_min=st.mpc.x_min, x_max=st.mpc.x_max)
    metrics = tracking_metrics(cl, **box, u_min=st.mpc.u_min, u_max=st.mpc.u_max)
    verdict = judge(cl, tol=st.tol, window=st.tol_window, **box)
    params = (
        plant.physical_params()
        if hasattr(plant, "physical_params")
        else {**plant.params.to_dict(), "rotor_max": plant.rotor_max}
    )
    if getattr(plant, "variant_key", None) is not None and len(_SPARE_PLANTS) < 2:
        _SPARE_PLANTS.append(plant)  # nothing returned refers to it
    return ScenarioResult(closed_loop=cl, metrics=metrics, verdict=verdict, plant=params)


#: MuJoCo plants of finished ``simulate`` runs, for the next runs of this process to reuse
#: (popped while in use, so concurrent runs never share one).
_SPARE_PLANTS: list = []


def track(
    task: Task,
    settings: TrackSettings | None = None,
    out_dir: str | os.PathLike | None = None,
    *,
    plots: bool = True,
    video=None,
    video_path: str | os.PathLike | None = None,
    progress: bool = False,
    force: bool = False,
) -> TrackRun:
    """Optimize ``task``, design the tracker, run it closed loop, write the files.

    ``video``: a ``quadmj.render.VideoOptions`` to render the run to ``video_path``
    (default ``out_dir/<task>_<controller>_<plant>[_<what differs>].mp4``), or None for
    no video. A folder or video holding another run is refused
    (``quadmj.outputs.claim``) unless ``force``.
    """
    import time

    from quadmj.outputs import claim, run_identity, track_video_path

    settings = settings or TrackSettings()
    if settings.model_path is not None:  # every input checked before any output exists
        from quadmj.files import load_mjcf

        load_mjcf(settings.model_path)
    if video is not None and video_path is not None:
        _check_video_path(video_path)
    if out_dir is not None:
        if video is not None and video_path is None:
            video_path = track_video_path(task, settings, out=out_dir, name=None)
        claim(
            out_dir,
            run_identity("track", task, settings),
            files=(video_path,) if video is not None else (),
            force=force,
            legacy=_legacy_identity(task, settings),
        )
    prepared = prepare(task, settings, progress=progress)
    timings = dict(prepared.timings)
    out = ensure_dir(out_dir) if out_dir is not None else None

    def run(scenario, bar_desc):
        bar = progress_bar(progress, desc=bar_desc, total=prepared.steps, unit="step")
        try:
            return simulate(prepared, scenario, progress=bar_callback(bar))
        finally:
            bar.close()

    t0 = time.perf_counter()
    result = run(settings.scenario, f"{settings.controller} on {settings.plant}")
    timings["simulate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ic_runs = tuple(
        (ic, run(dataclasses.replace(settings.scenario, perturb=ic), "other initial conditions"))
        for ic in settings.ics
    )
    timings["initial_conditions"] = time.perf_counter() - t0
    files: dict[str, pathlib.Path] = {}
    run_ = TrackRun(prepared, result, ic_runs, files, timings)
    if out is None:
        return run_
    files["closed_loop"] = save_npz(out / "closed_loop.npz", closed_loop_arrays(run_))
    if plots:
        t0 = time.perf_counter()
        files.update(write_track_plots(out, run_))
        timings["plots"] = time.perf_counter() - t0
    video_error = None
    if video is not None:
        from quadmj.render import RenderUnavailable

        t0 = time.perf_counter()
        path = pathlib.Path(video_path)
        ensure_dir(path.parent)
        plant_model = None
        if settings.plant == "mujoco":
            from quadmj.sim import MujocoPlant

            plant_model = MujocoPlant(
                dt=task.dt,
                model=settings.model_path,
                mismatch=settings.scenario.mismatch,
                params=task.params,
                rotor_limits=settings.rotor_limits,
            ).model
        try:
            files["video"] = render_run(
                path, run_, plant_model=plant_model, options=video, progress=progress
            )
        except RenderUnavailable as exc:  # no OpenGL here: everything but the video
            video_error = str(exc)
            print(f"quadmj: {exc}; no video written", file=sys.stderr)
        timings["video"] = time.perf_counter() - t0
    files["summary"] = out / "summary.json"
    summary = run_.summary()
    if video_error:
        summary["video_error"] = video_error
    save_json(files["summary"], summary)
    return run_


def _legacy_identity(task: Task, settings: TrackSettings) -> dict[str, Any]:
    """summary.json entries of the same run as written before run identities existed."""
    sc = settings.scenario
    return {
        "task": task.name,
        "controller": settings.controller,
        "plant": settings.plant,
        "perturbation": dict(sc.perturb),
        "mismatch": dataclasses.asdict(sc.mismatch),
        "model_path": str(settings.model_path or ""),
        "design_params": task.params.to_dict(),
    }


def closed_loop_arrays(run: TrackRun) -> dict[str, np.ndarray]:
    """The arrays of ``closed_loop.npz`` (see the module docstring)."""
    from quadmj.sim import hold_last

    cl, st = run.closed_loop, run.settings
    n = len(cl.t)
    extra = {}
    if cl.x_est is not None:  # output feedback: the measurements and the estimates
        extra = {
            "y": cl.y,
            "x_est": cl.x_est,
            "est_std": cl.est_std,
            "nis": cl.nis,
            "sensor_set": np.array(cl.sensor_set),
            "sensor_channels": np.array(cl.sensor_channels),
            "estimator": np.array(cl.estimator),
        }
    return extra | {
        "t": cl.t,
        "x": cl.x,
        "u": cl.u,
        "u_cmd": cl.u_cmd,
        "x_meas": cl.x_meas,
        "x_opt": cl.x_opt,
        "u_opt": cl.u_opt,
        "x_ref": hold_last(run.problem.reference.x, n),
        "u_ref": hold_last(run.problem.reference.u, max(n - 1, 0)),
        "dt": np.float64(run.task.dt),
        "rotor_max": np.float64(np.nan if cl.rotor_max is None else cl.rotor_max),
        "controller": np.array(cl.controller),
        "plant": np.array(cl.plant),
        "status": np.array(cl.status),
        "verdict": np.array(run.verdict.verdict),
        "task": np.array(run.task.name),
        "mismatch": np.array(json.dumps(dataclasses.asdict(st.scenario.mismatch))),
        "model_path": np.array(str(st.model_path or "")),
        "rotor_limits": np.array(st.rotor_limits),
        "ic_labels": np.array([_ic_label(ic) for ic, _ in run.ic_runs]),
        "ic_errors": np.array([hold_last(r.closed_loop.error, n) for _, r in run.ic_runs]).reshape(
            len(run.ic_runs), n, 8
        ),
    }


def _labels(controller: str, plant: str, settings: TrackSettings | None = None) -> dict:
    names = {"lqr": "TV-LQR", "lqr-plain": "TV-LQR (plain)", "mpc": "MPC"}
    labels = {
        "controller": names.get(controller, controller),
        "plant": "MuJoCo" if plant == "mujoco" else "Euler model",
    }
    if settings is not None and not settings.scenario.mismatch.is_nominal:
        labels["mismatch"] = settings.scenario.mismatch.describe()
    return labels


def render_run(path, run: TrackRun, *, plant_model=None, options=None, progress: bool = False):
    """The video of a tracking run: the flown trajectory in the plant's model (the shipped
    twin for the model plant), with the desired and the optimal paths."""
    from quadmj import render
    from quadmj.sim import hold_last

    cl = run.closed_loop
    n = len(cl.t)
    bar = progress_bar(progress, desc="render video", unit="frame")
    tick = bar_callback(bar)

    try:
        return render.render_video(
            path,
            cl.x,
            t=cl.t,
            model=plant_model,
            x_ref=hold_last(run.problem.reference.x, n),
            x_opt=cl.x_opt,
            u=cl.u,
            rotor_max=cl.rotor_max,
            labels={
                **_labels(cl.controller, cl.plant, run.settings),
                "verdict": run.verdict.verdict,
            },
            options=options or render.VideoOptions(),
            progress=tick if progress else None,
        )
    finally:
        bar.close()


def read_run(path, *, model_path=None) -> dict[str, Any]:
    """A saved run (``closed_loop.npz`` of track, or ``trajectory.npz`` of optimize) with
    the MuJoCo model it was simulated in (its recorded MJCF and mismatch, or
    ``model_path``): a dict of ``x`` [N+1, 8], ``t`` [N+1] s, ``x_ref``, ``x_opt`` (None
    when absent) and ``model`` (an MjModel)."""
    from quadmj.errors import InputError
    from quadmj.files import load_mjcf, load_npz
    from quadmj.twin import load_model
    from quadmj.variants import Mismatch, make_variant

    if model_path is not None:
        load_mjcf(model_path)
    what = "a closed_loop.npz (quadmj track) or trajectory.npz (quadmj optimize)"
    data = load_npz(path, what, required=("t", "x"))
    try:
        mm = Mismatch(**json.loads(str(data["mismatch"]))) if "mismatch" in data else Mismatch()
    except (ValueError, TypeError) as exc:
        raise InputError(f"{path}: its mismatch record is not a Mismatch ({exc})") from None
    recorded = str(data["model_path"]) if "model_path" in data else ""
    mpath = model_path or (recorded or None)
    model = make_variant(mm, path=mpath) if not mm.is_nominal else load_model(mpath)
    return {
        "x": data["x"],
        "t": data["t"],
        "x_ref": data.get("x_ref"),
        "x_opt": data.get("x_opt"),
        "model": model,
    }


def render_files(paths, out, *, options=None, model_path=None, progress: bool = False, labels=None):
    """A video of saved runs (``closed_loop.npz`` of track, ``trajectory.npz`` of optimize):
    one file gives one panel, several give a side-by-side video (e.g. LQR | MPC, nominal |
    mismatched plant). Each panel uses the model its run was simulated in (the recorded MJCF
    and mismatch), unless ``model_path`` is given, and is captioned from its run: controller,
    plant, mismatch, and the verdict of the ``summary.json`` beside it; an optimal trajectory
    is labelled as such. ``labels``: one caption per file (shown as "run")."""
    from quadmj import render
    from quadmj.errors import InputError
    from quadmj.files import load_mjcf, load_npz
    from quadmj.render.options import check_flight
    from quadmj.twin import load_model
    from quadmj.variants import Mismatch, make_variant

    if model_path is not None:
        load_mjcf(model_path)
    if labels is not None and len(labels) != len(paths):
        raise InputError(f"give one --label per file: {len(labels)} labels for {len(paths)} files")
    runs = []
    for i, p in enumerate(paths):
        what = "a closed_loop.npz (quadmj track) or trajectory.npz (quadmj optimize)"
        data = load_npz(p, what, required=("t", "x"))
        check_flight(data["x"], data["t"], data.get("x_ref"), data.get("x_opt"), where=str(p))
        try:
            mm = Mismatch(**json.loads(str(data["mismatch"]))) if "mismatch" in data else Mismatch()
        except (ValueError, TypeError) as exc:
            raise InputError(f"{p}: its mismatch record is not a Mismatch ({exc})") from None
        recorded = str(data["model_path"]) if "model_path" in data else ""
        mpath = model_path or (recorded or None)
        model = make_variant(mm, path=mpath) if not mm.is_nominal else load_model(mpath)
        runs.append(
            {
                "x": data["x"],
                "t": data["t"],
                "x_ref": data.get("x_ref"),
                "x_opt": data.get("x_opt"),
                "u": data.get("u") if data.get("u") is not None and len(data["u"]) else None,
                "rotor_max": _finite_or_none(data.get("rotor_max")),
                "labels": _file_labels(p, data, mm, None if labels is None else labels[i]),
                "model": model,
            }
        )
    bar = progress_bar(progress, desc="render video", unit="frame")
    tick = bar_callback(bar)

    options = options or render.VideoOptions()
    try:
        if len(runs) == 1:
            r = runs[0]
            return render.render_video(
                out,
                r["x"],
                t=r["t"],
                model=r["model"],
                x_ref=r["x_ref"],
                x_opt=r["x_opt"],
                u=r["u"],
                rotor_max=r["rotor_max"],
                labels=r["labels"],
                options=options,
                progress=tick if progress else None,
            )
        return render.render_side_by_side(
            out, runs, options=options, progress=tick if progress else None
        )
    finally:
        bar.close()


def _file_labels(path, data: dict, mismatch, caption: str | None) -> dict:
    """The captions of a saved run: ``caption``, controller, plant, mismatch and verdict (of
    the summary.json beside it), or "optimal (Newton)" for an optimize trajectory."""
    labels = {"run": caption} if caption else {}
    if "controller" not in data and "cost" in data:  # trajectory.npz of quadmj optimize
        task = str(data.get("task", "")) or "?"
        labels.update(
            trajectory=f"optimal (Newton), task {task}", cost=f"{float(data['cost']):.6g}"
        )
        return labels
    controller = str(data.get("controller", "")) or "closed loop"
    plant = str(data.get("plant", "")) or "mujoco"
    labels.update(_labels(controller, plant))
    if not mismatch.is_nominal:
        labels["mismatch"] = mismatch.describe()
    verdict = str(data["verdict"]) if "verdict" in data else None
    summary = pathlib.Path(path).with_name("summary.json")
    if verdict is None and summary.is_file():
        try:
            verdict = json.loads(summary.read_text()).get("verdict")
        except (OSError, ValueError, AttributeError):
            verdict = None  # an unreadable summary only loses the caption
    if verdict:
        labels["verdict"] = str(verdict)
    return labels


def _finite_or_none(value) -> float | None:
    """A recorded scalar as a float, None when absent or not finite (e.g. NaN: no limit)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _check_video_path(path) -> None:
    """The video's path must name an .mp4 file (checked before the run, not after it)."""
    from quadmj.errors import InputError

    p = pathlib.Path(path)
    if p.suffix.lower() != ".mp4":
        raise InputError(f"the video path must end in .mp4 (H.264 in MP4), got {str(p)!r}")
    if p.is_dir():
        raise InputError(f"the video path {str(p)!r} is a directory; expected a .mp4 file")


class RunFailed(RuntimeError):
    """A run that could not complete (the CLI's exit code 1)."""


def _ic_label(ic: dict) -> str:
    return ", ".join(f"{k}0 {v:+g}" for k, v in ic.items()) or "unperturbed"


def write_track_plots(out: pathlib.Path, run: TrackRun) -> dict[str, pathlib.Path]:
    """The chapter-4 plots of a tracking run; returns name -> path."""
    from quadmj import plots

    cl, st = run.closed_loop, run.settings
    names = _labels(cl.controller, cl.plant)
    label = f"{names['controller']} in {names['plant']}"
    main_label = _ic_label(dict(st.scenario.perturb))
    errors = {main_label: cl.error}
    for ic, r in run.ic_runs:
        errors[_ic_label(ic)] = r.closed_loop.error
    bounds = (None, None)
    if st.controller == "mpc" and getattr(st.mpc, "bounds", "report") == "report":
        bounds = (st.mpc.u_min, st.mpc.u_max)
    files = {
        "tracking_plot": plots.plot_tracking(
            out / "tracking.png",
            cl.t,
            cl.x,
            cl.u,
            cl.x_opt,
            cl.u_opt,
            title=f"Task {run.task.name}: {label}, {st.scenario.describe()}",
        ),
        "errors_plot": plots.plot_tracking_errors(
            out / "tracking_errors.png",
            cl.t,
            errors,
            title=f"Task {run.task.name}: {label}, tracking errors x - x* for several "
            "initial conditions",
        ),
        "inputs_plot": plots.plot_inputs(
            out / "inputs.png",
            cl.t,
            cl.u,
            cl.u_opt,
            lower=bounds[0],
            upper=bounds[1],
            rotor_max=cl.rotor_max,
            u_cmd=cl.u_cmd,
            title=f"Task {run.task.name}: {label}, inputs, verdict {run.verdict.verdict}"
            + (" (with the MPC's bounds)" if bounds[0] is not None else ""),
        ),
    }
    if "qp_time_ms" in cl.controller_stats:  # MPC: QP time per step vs budget and period
        from quadmj.mpc.plots import plot_solve_times

        files["solve_times_plot"] = plot_solve_times(
            out / "solve_times.png",
            {f"MPC ({cl.controller_stats['qp']})": cl.controller_stats},
            dt=run.task.dt,
            title=f"Task {run.task.name}: {label}, QP time per step",
        )
    if cl.x_est is not None:  # output feedback
        files["estimation_plot"] = plots.plot_estimation(
            out / "estimation.png",
            cl.t,
            cl.x,
            cl.x_est,
            cl.est_std if cl.estimator != "none" else None,
            title=f"Task {run.task.name}: {label}, {cl.sensor_set} sensors, "
            f"{cl.estimator.upper()} estimate vs true state",
        )
    return files
