"""The ``quadmj`` command line: a thin shell over the Python API.

Exit codes: 0 success, 1 a run or check that failed, 2 bad usage or bad input.
Heavy modules are imported inside the commands, so ``quadmj --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import sys
from collections.abc import Sequence

__all__ = ["entry", "main"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2) instead of a usage dump."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n(see '{self.prog} --help')\n")


def _cmd_check_model(args: argparse.Namespace) -> int:
    from quadmj.checkmodel import check_model

    if args.model is not None:
        from quadmj.files import load_mjcf

        load_mjcf(args.model)  # a bad file: one line naming it
    result = check_model(
        args.model, params=_params_from_args(args), samples=args.samples, seed=args.seed
    )
    with _stdout_guard():
        if args.json:
            print(json.dumps(_jsonable(result.to_dict()), indent=2))
        elif not args.quiet:
            print(result.format())
    return EXIT_OK if result.passed else EXIT_FAILED


def _params_from_args(args: argparse.Namespace):
    """The parameters of ``--set params.NAME=VALUE`` (None: the report's Table 1)."""
    from quadmj.errors import InputError
    from quadmj.tasks import get_task

    overrides = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key.startswith("params.") or key == "params.":
            raise InputError(f"check-model --set expects params.NAME=VALUE, got {item!r}")
        overrides[key] = value.strip()
    return get_task("2", overrides).params if overrides else None


@contextlib.contextmanager
def _stdout_guard():
    """Printing into a closed pipe (``quadmj ... | head``) ends the output quietly."""
    try:
        yield
        sys.stdout.flush()
    except BrokenPipeError:
        # Python flushes stdout again at exit: point it at /dev/null so that is quiet too.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _task_from_args(args: argparse.Namespace):
    """The task named by --task with --config, --set and the shortcut flags applied."""
    from quadmj.tasks import get_task, load_overrides

    overrides: dict = {}
    if getattr(args, "config", None):
        from quadmj.errors import InputError

        overrides.update(load_overrides(args.config))
        try:  # the file's own settings, checked first so that errors name it
            get_task(args.task).override(overrides)
        except InputError as exc:
            raise InputError(f"{args.config}: {exc}") from None
    for item in getattr(args, "set", None) or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            from quadmj.errors import InputError

            raise InputError(f"--set expects KEY=VALUE, got {item!r}")
        overrides[key.strip()] = value.strip()
    for flag, key in (
        ("dt", "dt"),
        ("method", "newton.method"),
        ("armijo", "armijo"),
        ("guess", "guess"),
        ("velocity", "velocity"),
        ("duration", "duration"),
    ):
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = value
    return get_task(args.task, overrides)


def _show_progress(args: argparse.Namespace) -> bool:
    return not args.quiet and not args.json and sys.stderr.isatty()


def _print_table(rows: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")


@contextlib.contextmanager
def _no_cyclic_gc():
    """Python's cyclic garbage collector off for a short, bounded command: its passes over
    the ~10^6 long-lived objects that importing numba and matplotlib creates cost ~0.15 s
    of a ~1 s command (and the memory held by cycles meanwhile is a few MB)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _cmd_optimize(args: argparse.Namespace) -> int:
    with _no_cyclic_gc():
        from quadmj.outputs import optimize_name
        from quadmj.runs import optimize

        task = _task_from_args(args)
        out = args.out or f"runs/{args.name or optimize_name(task)}"
        run = optimize(
            task, out, plots=not args.no_plots, progress=_show_progress(args), force=args.force
        )
    res = run.result
    with _stdout_guard():
        _print_optimize(args, task, run)
    return EXIT_OK if res.converged else EXIT_FAILED


def _print_optimize(args: argparse.Namespace, task, run) -> None:
    res = run.result
    if args.json:
        print(json.dumps(_jsonable(run.summary()), indent=2))
    elif not args.quiet:
        print(
            f"task {task.name} ({task.reference}, TT = {task.TT}, dt = {task.dt} s): "
            f"{res.status.value}"
        )
        _print_table(
            [
                ("cost", f"{res.cost:.10g}"),
                ("iterations", str(res.iterations)),
                ("solve time", f"{res.solve_time_s * 1e3:.1f} ms"),
                ("method", f"{task.newton.method}, Armijo c = {task.newton.armijo_c:g}"),
                ("message", res.message),
                (
                    "rotor limits" if run.rotor_limits()["within"] else "WARNING",
                    run.rotor_limits()["message"],
                ),
            ]
        )
        print("files:")
        _print_table([(k, str(v)) for k, v in run.files.items()])


def _track_settings(args: argparse.Namespace):
    from quadmj.mpc import MPCSettings
    from quadmj.runs import DEFAULT_ICS, TrackSettings
    from quadmj.sim import Scenario
    from quadmj.variants import Mismatch

    scenario = Scenario(
        perturb=args.perturb if args.perturb is not None else {"alpha": 0.3, "theta": 0.25},
        mismatch=Mismatch.parse(args.mismatch),
        noise_std=args.noise,
        seed=args.seed,
        sensors=args.sensors,
        estimator=args.estimator,
        sensor_noise=args.sensor_noise,
        process_noise=args.process_noise,
        disturbances=tuple(args.disturb or ()),
    )
    _check_controller_options(args)
    given = {name: getattr(args, dest) for name, dest, _ in _MPC_OPTIONS if _given(args, dest)}
    mpc = MPCSettings(**given)
    ics = () if args.no_ics else (tuple(args.ic) if args.ic else DEFAULT_ICS)
    return TrackSettings(
        controller=args.controller,
        plant=args.plant,
        model_path=args.model,
        scenario=scenario,
        rotor_limits=args.rotor_limits == "on",
        anti_windup=not args.no_anti_windup,
        integral=not args.no_integral,
        terminal=args.terminal,
        mpc=mpc,
        ics=ics,
        duration=args.sim_duration,
        tol=args.tol,
        tol_window=args.tol_window,
    )


_VIDEO_FLAGS = (
    ("size", "--size"),
    ("fps", "--fps"),
    ("camera", "--camera"),
    ("shadows", "--shadows"),
    ("no_inset", "--no-inset"),
    ("video", "--video"),
    ("speed", "--speed"),
    ("window", "--window"),
)


def _video_options(args: argparse.Namespace):
    if getattr(args, "no_video", False):
        given = [flag for dest, flag in _VIDEO_FLAGS if getattr(args, dest, None)]
        if given:
            print(
                f"quadmj {args.command}: warning: {', '.join(given)} ignored with --no-video",
                file=sys.stderr,
            )
        return None
    from quadmj.render import VideoOptions

    width, height = args.size or (640, 480)
    return VideoOptions(
        width=width,
        height=height,
        fps=args.fps or 30.0,
        camera=args.camera or VideoOptions.camera,
        shadows=args.shadows,
        inset=not args.no_inset,
        speed=args.speed or 1.0,
        window=args.window,
    )


#: The MPC's own options: MPCSettings field, argparse dest, flag (default None or False:
#: given only when set, so that they can be refused with another controller).
_MPC_OPTIONS = (
    ("horizon", "horizon", "--horizon"),
    ("weights", "mpc_weights", "--mpc-weights"),
    ("qp", "qp", "--qp"),
    ("bounds", "mpc_bounds", "--mpc-bounds"),
    ("budget_ms", "qp_budget", "--qp-budget"),
    ("relinearize", "relinearize", "--relinearize"),
)


def _given(args: argparse.Namespace, dest: str) -> bool:
    value = getattr(args, dest)
    return value is not None and value is not False


def _check_controller_options(args: argparse.Namespace) -> None:
    """Options of the other controller are an error, not silently ignored."""
    from quadmj.errors import InputError

    mpc_only = [flag for _, dest, flag in _MPC_OPTIONS if _given(args, dest)]
    if args.controller != "mpc" and mpc_only:
        verb = "applies" if len(mpc_only) == 1 else "apply"
        raise InputError(
            f"{', '.join(mpc_only)} {verb} to --controller mpc only (the controller is "
            f"{args.controller})"
        )
    if args.controller != "lqr" and args.no_anti_windup:
        raise InputError(
            "--no-anti-windup applies to --controller lqr only (the MPC bounds its inputs "
            "in the QP)"
        )


def _window(text: str) -> tuple[float, float]:
    """``T0:T1`` [s] -> (T0, T1)."""
    a, sep, b = text.partition(":")
    try:
        window = (float(a), float(b))
    except ValueError:
        window = ()
    if not sep or len(window) != 2 or not window[0] < window[1]:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds with T0 < T1, got {text!r}")
    return window


def _add_video_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--speed",
        type=_positive_float,
        help="playback speed: 2 plays 2 s of flight per second of video (default 1)",
    )
    p.add_argument(
        "--window",
        type=_window,
        metavar="T0:T1",
        help="film only the flight between T0 and T1 seconds, e.g. 8:20",
    )
    p.add_argument(
        "--size", type=_size, metavar="WxH", help="video size, even numbers (default 640x480)"
    )
    p.add_argument("--fps", type=_positive_float, help="video frame rate (default 30)")
    p.add_argument(
        "--camera",
        help="follow (default: follows the drone, an overview inset), or a camera of the "
        "model: side (fixed, the whole flight, a close-up inset) or track (at the drone)",
    )
    p.add_argument(
        "--shadows",
        action="store_true",
        help="shadow mapping (about twice the rendering time on a CPU)",
    )
    p.add_argument(
        "--no-inset",
        action="store_true",
        help="no inset (the overview, or with --camera side the close-up) in the corner",
    )


def _cmd_render(args: argparse.Namespace) -> int:
    from quadmj.files import regular_file
    from quadmj.io import ensure_dir
    from quadmj.outputs import render_video_path
    from quadmj.runs import render_files

    options = _video_options(args)
    path = render_video_path(args.files, out=args.out, video=args.video)
    if path.exists() and not args.quiet:
        print(f"quadmj render: replacing {path}", file=sys.stderr)
    for f in args.files:  # checked before any folder is made
        regular_file(f, "a closed_loop.npz (quadmj track) or trajectory.npz (quadmj optimize)")
    ensure_dir(path.parent)  # runs/X/, videos/ or the folder of --video
    path = render_files(  # no GL or a failed encoder: RenderUnavailable, one line in main
        args.files,
        path,
        options=options,
        model_path=args.model,
        progress=_show_progress(args),
        labels=args.label,
    )
    kind = "side-by-side video" if len(args.files) > 1 else "video"
    with _stdout_guard():
        if args.json:
            print(json.dumps({"video": str(path), "kind": kind, "inputs": args.files}, indent=2))
        elif not args.quiet:
            print(f"{kind}: {path}")
    return EXIT_OK


def _cmd_view(args: argparse.Namespace) -> int:
    from quadmj.viewer import NoDisplay, view

    try:
        view(args.file, speed=args.speed, loop=args.loop, model_path=args.model)
    except NoDisplay as exc:
        print(f"quadmj view: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def _cmd_track(args: argparse.Namespace) -> int:
    from quadmj.outputs import track_name, track_video_path
    from quadmj.runs import RunFailed, track

    task = _task_from_args(args)
    settings = _track_settings(args)
    out = args.out or f"runs/{args.name or track_name(task, settings)}"
    video = _video_options(args)
    video_path = None
    if video is not None:
        video_path = args.video or track_video_path(task, settings, out=args.out, name=args.name)
    try:
        run = track(
            task,
            settings,
            out,
            plots=not args.no_plots,
            video=video,
            video_path=video_path,
            progress=_show_progress(args),
            force=args.force,
        )
    except RunFailed as exc:
        print(f"quadmj track: {exc}", file=sys.stderr)
        return EXIT_FAILED
    summary = run.summary()
    with _stdout_guard():
        if args.json:
            print(json.dumps(_jsonable(summary), indent=2))
        elif not args.quiet:
            _print_track_table(run, summary)
    return EXIT_OK if run.ok else EXIT_FAILED


def _print_track_table(run, summary: dict) -> None:
    m, v = run.metrics, run.verdict
    print(
        f"task {run.task.name}: {summary['controller']} on {summary['plant']} "
        f"({summary['scenario']}): {v.verdict.upper()}"
    )
    limits = (
        "off (the report's unlimited rotors)"
        if v.rotor_max_thrust is None
        else f"[0, {v.rotor_max_thrust:.3f}] N per rotor; saturated in "
        f"{100 * v.saturation_share:.1f} % of steps; asked up to "
        f"{v.max_limit_excess:.3f} N beyond"
    )
    rows = [
        ("verdict", f"{v.verdict} (tolerance {v.tol * 1e3:g} mm over the last {v.window:g} s)"),
        *[("", reason) for reason in v.reasons],
        (
            "optimal cost",
            f"{run.optimization.cost:.10g} ({run.optimization.iterations} "
            f"Newton iterations, {run.optimization.solve_time_s * 1e3:.0f} ms)",
        ),
        ("final position error", f"{m['final_error'] * 1e3:.3f} mm"),
        ("max position error", f"{m['max_error'] * 1e3:.1f} mm"),
        ("rms position error", f"{m['rms_error'] * 1e3:.2f} mm"),
        ("error after 5 s (max)", _mm(m["max_error_after_s"]["value"])),
        (
            "settling (< 5 mm)",
            "never" if m["settling_time_s"] is None else f"{m['settling_time_s']:.2f} s",
        ),
        ("rotor limits", limits),
        ("load swing", f"max {v.swing_max:.3f} rad, residual +-{v.swing_residual:.4f} rad"),
        (
            "closed loop",
            f"{run.closed_loop.wall_time_s:.2f} s wall, "
            f"{summary['real_time_factor']:.0f}x real time",
        ),
    ]
    if "estimation" in m:  # output feedback
        est = m["estimation"]
        text = (
            f"{est['sensor_set']}, {est['estimator']}: rms xp {est['rms']['xp'] * 1e3:.2f} mm, "
            f"alpha {est['rms']['alpha'] * 1e3:.2f} mrad"
        )
        if "nees" in est:
            lo, hi = est["nees"]["bounds"]
            text += (
                f"; NEES {est['nees']['mean']:.3g} ({est['nees']['verdict']}, "
                f"[{lo:.2f}, {hi:.2f}]); {est['step_time_us']['p50']:.1f} us/step"
            )
        rows.append(("estimation", text))
    if "solve_time_ms" in m:
        s_ = m.get("qp_time_ms", m["solve_time_ms"])  # update + solve on the wall clock
        rows.append(
            (
                f"MPC QP ({run.settings.mpc.qp})",
                f"p50 {s_['p50']:.3f} ms, p99 {s_['p99']:.3f} ms, max {s_['max']:.2f} ms "
                f"(update + solve; the solver's own p50 {m['solve_time_ms']['p50']:.3f} ms); "
                f"{v.qp_failures} failed QPs, {m.get('budget_overruns', 0)} over the "
                f"{m.get('budget_ms', float('nan')):g} ms budget, "
                f"{v.deadline_misses} deadline misses",
            )
        )
    opt_limits = summary["optimum_rotor_limits"]
    if not opt_limits["within"]:
        rows.append(("WARNING", f"the optimal trajectory: {opt_limits['message']}"))
    check = summary["model_check"]
    if not check.get("passed", True):
        rows.append(
            (
                "WARNING",
                f"the plant's model ({check['model']}) fails check-model against the design "
                "parameters (run quadmj check-model --model FILE)",
            )
        )
    for ic in summary["initial_conditions"]:
        label = ", ".join(f"{k}0 {val:+g}" for k, val in ic["perturbation"].items())
        rows.append(
            (
                f"from {label or 'x*_0'}",
                f"{ic['verdict']}: final {ic['final_error'] * 1e3:.3f} mm, max "
                f"{ic['max_error'] * 1e3:.1f} mm",
            )
        )
    _print_table(rows)
    print("files:")
    _print_table([(k, str(val)) for k, val in run.files.items()])


def _mm(value) -> str:
    return "n/a" if value is None else f"{value * 1e3:.3f} mm"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT, e.g. 640x480, got {text!r}"
        ) from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError(
            f"video size must be even numbers (H.264), at least 16x16, got {text!r}"
        )
    return w, h


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _jsonable(data):
    from quadmj.io import to_jsonable

    return to_jsonable(data)


#: The registered tasks (quadmj.tasks.TASKS), spelled out so that --help imports nothing.
TASK_NAMES = ("1", "2", "doubles")


def _add_task_options(p: argparse.ArgumentParser, *, default_task: str | None = None) -> None:
    """--task (required unless ``default_task``) and the task-setting options."""
    p.add_argument(
        "--task",
        required=default_task is None,
        default=default_task,
        metavar="TASK",
        help="task: 1 (step), 2 (smooth) or doubles (double S)"
        + (f" (default {default_task})" if default_task else ""),
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a task setting, e.g. dt=0.005, Q=20,45,5,5,4,5,20,4, "
        "newton.rtol=1e-12, params.m=0.05 (repeatable)",
    )
    p.add_argument("--config", metavar="FILE.toml", help="overrides from a TOML file")
    p.add_argument("--dt", type=float, help="time step [s] (default 0.01)")
    p.add_argument("--duration", type=float, help="horizon [s] (default 10 for task 1, else 30)")
    p.add_argument(
        "--method",
        choices=("regularized", "exact"),
        help="Newton Hessian: the report's regularized one (default) or exact",
    )
    p.add_argument(
        "--armijo",
        choices=("conventional", "report"),
        help="Armijo constant: conventional c = 1e-4 (default) or the report's 0.5",
    )
    p.add_argument(
        "--guess",
        choices=("hover", "quasistatic"),
        help="initial guess (default hover at the first equilibrium)",
    )
    p.add_argument(
        "--velocity",
        choices=("report", "consistent"),
        help="velocity references: zero as in the report (default) or consistent",
    )


def _add_output_options(p: argparse.ArgumentParser, default_out: str) -> None:
    """The options every command that writes a run shares, with one meaning each."""
    p.add_argument(
        "--out", metavar="DIR", help=f"output folder (default runs/{default_out}, or runs/NAME)"
    )
    p.add_argument(
        "--name", metavar="NAME", help="the run's name: runs/NAME/ (and videos/NAME.mp4)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the files of a different run at the same place (default: refuse)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    _add_print_options(p)


def _add_print_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bars, no table")


def _build_parser() -> argparse.ArgumentParser:
    from quadmj import __version__

    parser = _Parser(
        prog="quadmj",
        description=(
            "Planar quadrotor with a suspended load: analytic model, MuJoCo twin, "
            "optimal trajectories and LQR/MPC tracking."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"quadmj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser(
        "check-model",
        help="check the MuJoCo twin against the analytic model",
        description=(
            "Compare an MJCF with the report's analytic model: (a) accelerations at random "
            "states and inputs, (b) mjd_transitionFD against the analytic A, B (the "
            "difference must shrink as dt^2), (c) open-loop rollouts against the continuous "
            "solution. Exit code 1 when (a) or (b) is out of tolerance."
        ),
        epilog=(
            "examples:\n  quadmj check-model\n  quadmj check-model --model my_twin.xml --json\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", metavar="FILE", help="MJCF to check (default: the shipped twin)")
    p.add_argument(
        "--samples", type=_positive_int, default=1000, help="random states for (a) (default 1000)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--set",
        action="append",
        metavar="params.NAME=VALUE",
        help="compare against changed parameters, e.g. params.m=0.05 (repeatable)",
    )
    _add_print_options(p)
    p.set_defaults(func=_cmd_check_model)

    p = sub.add_parser(
        "optimize",
        help="compute an optimal trajectory (regularized Newton method)",
        description=(
            "Solve task 1 (step), 2 (smooth) or doubles (double S) with the report's Newton "
            "method and write trajectory.npz, summary.json and the plots to --out. "
            "Exit code 1 when Newton does not converge."
        ),
        epilog=(
            "examples:\n"
            "  quadmj optimize --task 2\n"
            "  quadmj optimize --task 1 --method exact --out runs/step-exact\n"
            "  quadmj optimize --task doubles --armijo report --set newton.rtol=1e-12\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_task_options(p, default_task="2")
    _add_output_options(p, "optimize-task<TASK>[-<changed settings>]")
    p.set_defaults(func=_cmd_optimize)

    p = sub.add_parser(
        "track",
        help="track the optimal trajectory with LQR or MPC in MuJoCo (the main job)",
        description=(
            "Optimize the task, design a tracking controller on the analytic model (time-"
            "varying LQR with integral action, or MPC) and run it closed loop in the "
            "MuJoCo twin (or on the model) from the report's perturbed start, rotors limited "
            "to [0, F_max]; write closed_loop.npz, summary.json, plots and an MP4 video. "
            "The verdict: tracked (position error <= --tol over the last --tol-window s), "
            "offset or diverged. Exit code 1 unless tracked (or when the optimization does "
            "not converge)."
        ),
        epilog=(
            "examples:\n"
            "  quadmj track --task 2                      # LQR in MuJoCo, video in videos/\n"
            "  quadmj track --task 2 --controller mpc --no-video\n"
            "  quadmj track --task 2 --mismatch load_mass=1.3 --no-integral\n"
            "  quadmj track --task 2 --perturb theta=0.1 --plant model\n"
            "  quadmj track --task 2 --model my_twin.xml --mismatch air_density=1.2,wind=2\n"
            "  quadmj track --task 2 --disturb impulse:load:fx=0.05,t=10\n"
            "  quadmj track --task 2 --rotor-limits off   # the report's unlimited rotors\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_task_options(p, default_task="2")
    p.add_argument(
        "--controller",
        choices=("lqr", "mpc"),
        default="lqr",
        help="tracking controller (default lqr)",
    )
    p.add_argument(
        "--plant",
        choices=("mujoco", "model"),
        default="mujoco",
        help="plant: the MuJoCo twin (default) or the analytic model",
    )
    p.add_argument("--model", metavar="FILE.xml", help="MJCF of the MuJoCo plant")
    p.add_argument(
        "--perturb",
        metavar="NAME=VALUE,...",
        help="initial-state offsets from x*_0 (default alpha=0.3,theta=0.25; '' none)",
    )
    p.add_argument(
        "--mismatch",
        metavar="NAME=VALUE,...",
        help="plant changes: load_mass, link_length, drone_mass, drone_inertia, "
        "rotor_arm, rotor_max (scales), air_density, wind, gust, gust_period, "
        "actuator_lag, seed",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="STD",
        help="Gaussian sensor noise std on every state (default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    # Output feedback (quadmj.sensors, quadmj.estimation).
    p.add_argument(
        "--sensors",
        choices=("full", "pose+encoder", "pose+imu"),
        help="measure with these sensors and control the estimate (default: the true state)",
    )
    p.add_argument(
        "--estimator",
        choices=("ekf", "iekf", "none"),
        default="ekf",
        help="state estimator for --sensors (default ekf; iekf: iterated EKF; none only with full)",
    )
    p.add_argument(
        "--sensor-noise",
        metavar="NAME=VALUE,...",
        help="sensor noise stds: position, pitch, encoder, accel, gyro, accel_bias, "
        "gyro_bias, velocity, rate, scale (x defaults); 'off' for none",
    )
    p.add_argument(
        "--process-noise",
        metavar="NAME=VALUE,...",
        help="EKF process noise stds: force_sum, force_diff, accel_x, accel_y, "
        "accel_alpha, accel_theta",
    )
    p.add_argument(
        "--disturb",
        action="append",
        metavar="KIND:BODY:NAME=VALUE,...",
        help="external force on the drone or load: impulse (N s), step or periodic (N), e.g. "
        "impulse:load:fx=0.05,t=10 or step:drone:fx=0.02,t=5,duration=2 (repeatable)",
    )
    p.add_argument(
        "--rotor-limits",
        choices=("on", "off"),
        default="on",
        help="each rotor's thrust in [0, F_max], F_max = (M+m) g by default, set with "
        "--set params.F_max=... (default on; off: the report's unlimited rotors)",
    )
    p.add_argument(
        "--no-anti-windup",
        action="store_true",
        help="keep integrating while a rotor is saturated (--controller lqr only)",
    )
    p.add_argument(
        "--tol",
        type=_positive_float,
        default=0.005,
        metavar="M",
        help="verdict: position error tolerance [m] (default 0.005)",
    )
    p.add_argument(
        "--tol-window",
        type=_positive_float,
        default=5.0,
        metavar="S",
        help="verdict: over the last S seconds of the run (default 5)",
    )
    p.add_argument(
        "--no-integral", action="store_true", help="plain TV-LQR (the report's), no integral action"
    )
    p.add_argument(
        "--terminal",
        choices=("dare", "QT"),
        default="dare",
        help="regulator terminal cost: infinite-horizon at the end (default) or QT",
    )
    p.add_argument(
        "--horizon",
        type=_positive_int,
        help="MPC prediction horizon in steps (default 20; --controller mpc only)",
    )
    p.add_argument(
        "--mpc-weights",
        choices=("tracking", "report"),
        help="MPC weights: the tracking LQR's with its cost-to-go (default) or the "
        "report's Q = I, R = 0.5 I, QT = 10 I",
    )
    p.add_argument(
        "--qp",
        choices=("daqp", "osqp"),
        help="MPC QP back end: DAQP on the QP condensed to the inputs (default) or OSQP "
        "on the sparse QP",
    )
    p.add_argument(
        "--mpc-bounds",
        choices=("rotor", "report"),
        help="MPC input bounds: each rotor in [0, F_max] (default) or the report's "
        "|Fs| <= 10, |Fd| <= 0.5",
    )
    p.add_argument(
        "--relinearize",
        action="store_true",
        help="MPC (DAQP): linearize about the previous predicted trajectory at every step "
        "(real-time iteration) instead of the optimal one",
    )
    p.add_argument(
        "--qp-budget",
        type=float,
        default=None,
        metavar="MS",
        help="MPC time budget per QP in ms (default half the control period); a QP over "
        "it is not used (the previous plan, shifted)",
    )
    p.add_argument(
        "--ic",
        action="append",
        metavar="NAME=VALUE,...",
        help="extra initial condition for the error plot (repeatable)",
    )
    p.add_argument("--no-ics", action="store_true", help="no extra initial conditions")
    p.add_argument(
        "--sim-duration",
        type=_positive_float,
        metavar="S",
        help="simulate only the first S seconds",
    )
    p.add_argument("--no-video", action="store_true", help="skip the MP4 video")
    p.add_argument(
        "--video",
        metavar="FILE.mp4",
        help="video file (default videos/task<T>_<controller>_<plant>[_<what differs>].mp4, "
        "or OUT/<that name>.mp4 with --out)",
    )
    _add_video_options(p)
    _add_output_options(p, "track-task<T>-<controller>-<plant>[-<what differs>]")
    p.set_defaults(func=_cmd_track)

    p = sub.add_parser(
        "render",
        help="render saved closed loops (closed_loop.npz) to an MP4",
        description=(
            "Film one or more closed_loop.npz files (written by quadmj track) with MuJoCo's "
            "offscreen renderer. Several files give one side-by-side video, e.g. LQR | MPC "
            "or nominal | mismatched plant; each panel uses the model its run was "
            "simulated in."
        ),
        epilog=(
            "examples:\n"
            "  quadmj render runs/track-task2-lqr-mujoco/closed_loop.npz\n"
            "  quadmj render runs/lqr/closed_loop.npz runs/mpc/closed_loop.npz "
            "--video videos/lqr_vs_mpc.mp4\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", nargs="+", metavar="FILE.npz", help="closed_loop.npz file(s)")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="output folder (default: beside the first file for one file, videos/ for several)",
    )
    p.add_argument(
        "--video",
        metavar="FILE.mp4",
        help="video file (default <run>/closed_loop.mp4, or videos/<run1>_vs_<run2>.mp4)",
    )
    p.add_argument("--model", metavar="FILE.xml", help="film with this MJCF instead")
    p.add_argument(
        "--label",
        action="append",
        metavar="TEXT",
        help="caption of each file's panel, in order (repeat once per file)",
    )
    _add_video_options(p)
    _add_print_options(p)
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser(
        "view",
        help="replay a saved run in MuJoCo's interactive viewer (needs a display)",
        description=(
            "Replay closed_loop.npz (quadmj track) or trajectory.npz (quadmj optimize) in "
            "MuJoCo's interactive viewer, time-synchronized, in the model the run was "
            "simulated in, with the desired (blue) and optimal (green) drone paths. Space "
            "pauses and resumes. Without a display it says so (exit code 2)."
        ),
        epilog="examples:\n  quadmj view runs/track-task2-lqr-mujoco/closed_loop.npz --speed 2\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE.npz", help="closed_loop.npz or trajectory.npz")
    p.add_argument(
        "--speed", type=_positive_float, default=1.0, help="run seconds per second (default 1)"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--model", metavar="FILE.xml", help="show with this MJCF instead")
    p.set_defaults(func=_cmd_view)

    _add_sweep_parser(sub)
    _add_tune_parser(sub)
    return parser


# -- sweep: robustness campaigns (quadmj.campaign) ------------------------------------------

_SWEEP_SPEC_FLAGS = (
    "task", "set", "config", "controllers", "vary", "samples", "seed", "perturb", "mismatch",
    "noise", "plant", "model", "rotor_limits", "no_anti_windup", "no_integral", "terminal",
    "horizon", "mpc_weights", "qp", "mpc_bounds", "relinearize", "qp_budget",
    "sim_duration", "tol", "tol_window", "sensors", "estimator", "sensor_noise", "process_noise",
)  # fmt: skip


def _add_sweep_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="robustness campaign: every controller on many sampled scenarios",
        description=(
            "Run every controller on every scenario of a campaign (NAME=LO:HI ranges drawn "
            "by a Latin hypercube, NAME=a,b,c grid axes; the same draws for every "
            "controller) and write DIR/campaign.sqlite (one row per run, committed as runs "
            "finish: the same command resumes), runs.csv, summary.json and plots. Runs on "
            "a local process pool (default), a Dask LocalCluster (--workers N) or an "
            "existing Dask cluster (--scheduler ADDRESS). 'quadmj sweep show DIR --run ID' "
            "re-runs one scenario with its video. Exit code 0 when the campaign completes, "
            "whatever its verdicts."
        ),
        epilog=(
            "examples:\n"
            "  quadmj sweep --task 2 --vary load_mass=0.5:1.6 --vary actuator_lag=0.002:0.03 "
            "--samples 64 --out runs/sweep\n"
            "  quadmj sweep --controllers lqr --vary alpha=-1:1 --vary theta=-0.4:0.4 "
            "--workers 2\n"
            "  quadmj sweep campaign.toml --scheduler tcp://10.0.0.5:8786\n"
            "  quadmj sweep show runs/sweep --worst mpc\n"
            "axes: any Mismatch field (load_mass, link_length, drone_mass, drone_inertia,\n"
            "  rotor_arm, rotor_max, air_density, wind, gust, gust_period, actuator_lag,\n"
            "  seed = gust seed), any initial offset (xp, yp, alpha, theta, vx, vy,\n"
            "  w_alpha, w_theta), noise (sensor noise std), noise_seed\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "target",
        nargs="*",
        metavar="SPEC.toml | show DIR",
        help="a campaign TOML file, or 'show DIR' to re-run one run of a campaign",
    )
    p.add_argument("--task", help="task: 1, 2 (default) or doubles")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="task override")
    p.add_argument("--config", metavar="FILE.toml", help="task overrides from a TOML file")
    p.add_argument("--controllers", metavar="LIST", help="comma list (default lqr,mpc)")
    p.add_argument(
        "--vary",
        action="append",
        metavar="NAME=LO:HI|NAME=a,b,c",
        help="a varied axis: a uniform range or a grid (repeatable)",
    )
    p.add_argument("--samples", type=_positive_int, help="range draws per grid point (default 16)")
    p.add_argument("--seed", type=int, help="sampling seed (default 0)")
    p.add_argument(
        "--perturb",
        metavar="NAME=VALUE,...",
        help="base initial offsets (default alpha=0.3,theta=0.25; '' none); a varied "
        "offset replaces its base value",
    )
    p.add_argument("--mismatch", metavar="NAME=VALUE,...", help="base plant changes")
    p.add_argument("--noise", type=float, metavar="STD", help="base sensor noise std")
    p.add_argument(
        "--sensors",
        choices=("full", "pose+encoder", "pose+imu"),
        help="output feedback as in track: measure with these sensors, control the estimate "
        "(the sensor_noise axis scales their noise)",
    )
    p.add_argument("--estimator", choices=("ekf", "iekf", "none"), help="for --sensors (ekf)")
    p.add_argument("--sensor-noise", metavar="NAME=VALUE,...", help="as in track")
    p.add_argument("--process-noise", metavar="NAME=VALUE,...", help="as in track")
    p.add_argument("--plant", choices=("mujoco", "model"), help="plant (default mujoco)")
    p.add_argument("--model", metavar="FILE.xml", help="MJCF of the MuJoCo plant")
    p.add_argument(
        "--rotor-limits", choices=("on", "off"), help="rotor thrusts in [0, F_max] (default on)"
    )
    p.add_argument(
        "--no-anti-windup", action="store_true", default=None, help="LQR without anti-windup"
    )
    p.add_argument("--no-integral", action="store_true", default=None, help="plain TV-LQR")
    p.add_argument("--terminal", choices=("dare", "QT"), help="regulator terminal cost")
    p.add_argument("--horizon", type=_positive_int, help="MPC horizon (default 20)")
    p.add_argument("--mpc-weights", choices=("tracking", "report"), help="MPC weights")
    p.add_argument("--qp", choices=("daqp", "osqp"), help="MPC QP back end (default daqp)")
    p.add_argument("--mpc-bounds", choices=("rotor", "report"), help="MPC input bounds")
    p.add_argument(
        "--relinearize", action="store_true", default=None, help="MPC real-time iteration"
    )
    p.add_argument(
        "--qp-budget",
        type=_positive_float,
        metavar="MS",
        help="MPC wall-clock budget per QP (default: none, so that verdicts do not depend "
        "on the machine's load)",
    )
    p.add_argument(
        "--sim-duration", type=_positive_float, metavar="S", help="simulate the first S s"
    )
    p.add_argument(
        "--tol", type=_positive_float, metavar="M", help="verdict tolerance (default 0.005 m)"
    )
    p.add_argument(
        "--tol-window",
        type=_positive_float,
        metavar="S",
        help="the tolerance holds over the last S seconds (default 5)",
    )
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/sweep-task<T>)")
    p.add_argument(
        "--jobs", type=_positive_int, metavar="N", help="local process pool size (default: cores)"
    )
    p.add_argument(
        "--workers", type=_positive_int, metavar="N", help="a Dask LocalCluster of N workers"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler: tcp://HOST:PORT or a scheduler JSON file",
    )
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--run", metavar="ID", help="show: the run to re-run (run_id)")
    p.add_argument("--worst", metavar="CONTROLLER", help="show: that controller's worst run")
    p.add_argument("--no-video", action="store_true", help="show: no MP4 video")
    _add_video_options(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    p.set_defaults(func=_cmd_sweep)


def _sweep_spec(args: argparse.Namespace):
    """(CampaignSpec, out folder) from a TOML file or the flags."""
    from quadmj.campaign.spec import (
        CampaignSpec,
        RunOptions,
        load_spec_file,
        parse_axis,
        parse_controllers,
    )
    from quadmj.errors import InputError

    if args.target:
        if len(args.target) > 1:
            raise InputError(f"sweep takes one SPEC.toml (or 'show DIR'), got {args.target}")
        given = [f"--{f.replace('_', '-')}" for f in _SWEEP_SPEC_FLAGS if getattr(args, f)]
        if given:
            raise InputError(f"{args.target[0]} is the spec; drop {', '.join(given)}")
        spec, out = load_spec_file(args.target[0])
        return spec, args.out or out or f"runs/sweep-task{spec.task}"
    task = args.task or "2"
    overrides: dict = {}
    if args.config:
        from quadmj.tasks import load_overrides

        overrides.update(load_overrides(args.config))
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set expects KEY=VALUE, got {item!r}")
        overrides[key.strip()] = value.strip()
    run = {
        k: v
        for k, v in {
            "plant": args.plant,
            "model_path": args.model,
            "rotor_limits": None if args.rotor_limits is None else args.rotor_limits == "on",
            "anti_windup": False if args.no_anti_windup else None,
            "integral": False if args.no_integral else None,
            "terminal": args.terminal,
            "horizon": args.horizon,
            "mpc_weights": args.mpc_weights,
            "qp": args.qp,
            "mpc_bounds": args.mpc_bounds,
            "relinearize": args.relinearize,
            "qp_budget": args.qp_budget,
            "sim_duration": args.sim_duration,
            "tol": args.tol,
            "tol_window": args.tol_window,
            "sensors": args.sensors,
            "estimator": args.estimator,
            "sensor_noise": args.sensor_noise,
            "process_noise": args.process_noise,
        }.items()
        if v is not None
    }
    spec = CampaignSpec(
        task=task,
        controllers=parse_controllers(args.controllers or "lqr,mpc"),
        axes=tuple(parse_axis(v) for v in args.vary or ()),
        samples=args.samples or 16,
        seed=args.seed or 0,
        perturb=args.perturb,
        mismatch=args.mismatch or "",
        noise=args.noise or 0.0,
        run=RunOptions(**run),
        overrides=overrides,
    )
    return spec, args.out or f"runs/sweep-task{task}"


def _cmd_sweep(args: argparse.Namespace) -> int:
    from quadmj.errors import InputError

    if args.target[:1] == ["show"]:
        return _cmd_sweep_show(args)
    for flag in ("run", "worst"):
        if getattr(args, flag):
            raise InputError(f"--{flag} belongs to 'quadmj sweep show DIR'")
    from quadmj.campaign.executors import make_executor
    from quadmj.campaign.store import check_resumable
    from quadmj.campaign.sweep import sweep

    spec, out = _sweep_spec(args)
    executor = make_executor(jobs=args.jobs, workers=args.workers, scheduler=args.scheduler)
    check_resumable(out, spec)
    if not args.quiet and not args.json:
        print(f"sweep {spec.describe()} on the {executor.describe()} -> {out}", file=sys.stderr)
    try:
        result = sweep(
            spec, out, executor=executor, progress=_show_progress(args), plots=not args.no_plots
        )
    except KeyboardInterrupt:
        print(
            f"quadmj sweep: interrupted; finished runs are in {out}/campaign.sqlite, "
            "run the same command to resume",
            file=sys.stderr,
        )
        return 130
    summary = result.summary
    if args.json:
        print(json.dumps(_jsonable(summary), indent=2))
    elif not args.quiet:
        rate = result.ran / max(result.timings.get("runs", 0.0), 1e-9)
        print(
            f"{summary['runs']} runs ({result.ran} now, {result.skipped} already done"
            + (f", {rate:.1f} runs/s" if result.ran else "")
            + f"), tol {spec.run.tol:g} m over the last {spec.run.tol_window:g} s"
        )
        rows = []
        for name, c in summary["controllers"].items():
            lo, hi = c["ci95"]
            rows.append(
                (
                    name,
                    f"tracked {c['tracked']}/{c['runs']} = {c['success_rate']:.0%} "
                    f"[{lo:.0%}, {hi:.0%}]; offset {c['offset']}, diverged "
                    f"{c['diverged']}, error {c['error']}; tail error p50 "
                    f"{_mm(c['error_p50'])}, p90 {_mm(c['error_p90'])}; worst "
                    f"{c['worst_run_id']}",
                )
            )
        _print_table(rows)
        print("files:")
        _print_table([(k, str(v)) for k, v in result.files.items()])
    return EXIT_OK


def _cmd_sweep_show(args: argparse.Namespace) -> int:
    from quadmj.errors import InputError

    if len(args.target) != 2:
        raise InputError("usage: quadmj sweep show DIR (--run ID | --worst CONTROLLER)")
    video = _video_options(args)
    if video is not None:
        from quadmj.render import select_gl_backend

        select_gl_backend()
    from quadmj.campaign.sweep import show

    row, run = show(
        args.target[1], run_id=args.run, worst=args.worst, video=video,
        plots=not args.no_plots, progress=_show_progress(args),
    )  # fmt: skip
    summary = run.summary()
    if args.json:
        print(json.dumps(_jsonable({"row": row, "run": summary}), indent=2))
    elif not args.quiet:
        print(
            f"{row['run_id']}: recorded {row['verdict']} (tail error {_mm(row['tail_error'])}),"
            f" re-run {summary['status']}, final error {_mm(summary['final_error'])}"
        )
        _print_table([(k, str(v)) for k, v in run.files.items()])
    return EXIT_OK


# -- tune: automatic weight tuning (quadmj.tuning) ------------------------------------------


def _add_tune_parser(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune the tracking weights with Optuna over a robustness campaign",
        description=(
            "An Optuna study over the tracking weights (tracking.Q, R, Qi; for MPC its "
            "terminal scale): each trial runs a training campaign of N scenarios (drawn as "
            "in 'quadmj sweep') and scores it (failures, 90th-percentile RMS error, control "
            "effort); hopeless trials are pruned from partial campaigns. The best weights and "
            "the starting ones then run a held-out campaign of M scenarios drawn with another "
            "seed. Writes DIR/study.sqlite (the same command resumes; --trials is the total), "
            "tuned.toml (a [tracking] table for track/sweep --config), summary.json, plots."
        ),
        epilog=(
            "examples:\n"
            "  quadmj tune --controller lqr --vary load_mass=0.5:1.6 "
            "--vary actuator_lag=0.002:0.03 --train-samples 16 --val-samples 32 --trials 40 "
            "--out runs/tune-lqr\n"
            "  quadmj tune ... --sampler cmaes --param Qi=1e3:1e6 --space space.toml\n"
            "  several processes or machines on one study (same command, shared database):\n"
            "  quadmj tune ... --storage postgresql://user:pw@db-host/quadmj --trials 200\n"
            "  quadmj track --config runs/tune-lqr/tuned.toml\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", default="2", help="task: 1, 2 (default) or doubles")
    p.add_argument("--controller", choices=("lqr", "mpc"), default="lqr", help="default lqr")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="task override; tracking.* set the starting weights")  # fmt: skip
    p.add_argument("--config", metavar="FILE.toml", help="task overrides ([tracking] table ...)")
    p.add_argument("--vary", action="append", metavar="NAME=LO:HI|NAME=a,b,c",
                   help="a varied axis of the campaigns, as in sweep (repeatable)")  # fmt: skip
    p.add_argument("--train-samples", type=_positive_int, default=16, metavar="N",
                   help="training scenarios per trial (default 16)")  # fmt: skip
    p.add_argument("--val-samples", type=_positive_int, default=32, metavar="M",
                   help="held-out scenarios (default 32)")  # fmt: skip
    p.add_argument("--trials", type=_positive_int, default=30, metavar="K",
                   help="total finished trials of the study (default 30)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="training draws and sampler seed")
    p.add_argument("--val-seed", type=int, help="held-out draws seed (default seed + 1)")
    p.add_argument("--sampler", choices=("tpe", "cmaes", "random"), default="tpe")
    p.add_argument("--pruner", choices=("median", "none"), default="median")
    p.add_argument("--batch", type=_positive_int, metavar="B",
                   help="runs between pruning checks (default N/4)")  # fmt: skip
    p.add_argument("--space", metavar="FILE.toml", help="search space: a [space] table")
    p.add_argument("--param", action="append", metavar="NAME=LO:HI[:lin]",
                   help="add or change one searched parameter (repeatable)")  # fmt: skip
    p.add_argument("--storage", metavar="URL", help="Optuna RDB storage (default DIR/study.sqlite)")
    p.add_argument("--study-name", default="quadmj-tune", help="study name in the storage")
    p.add_argument("--perturb", metavar="NAME=VALUE,...",
                   help="base initial offsets (default alpha=0.3,theta=0.25)")  # fmt: skip
    p.add_argument("--mismatch", metavar="NAME=VALUE,...", help="base plant changes")
    p.add_argument("--noise", type=float, metavar="STD", default=0.0, help="base sensor noise")
    p.add_argument("--plant", choices=("mujoco", "model"), default="mujoco")
    p.add_argument("--rotor-limits", choices=("on", "off"), default="on")
    p.add_argument("--sim-duration", type=_positive_float, metavar="S", help="simulate S s")
    p.add_argument("--tol", type=_positive_float, default=0.005, metavar="M")
    p.add_argument("--tol-window", type=_positive_float, default=5.0, metavar="S")
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/tune-<controller>)")
    p.add_argument("--jobs", type=_positive_int, metavar="N",
                   help="local process pool size (default: cores; 1: in this process)")  # fmt: skip
    p.add_argument("--workers", type=_positive_int, metavar="N", help="a Dask LocalCluster")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler")
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    p.set_defaults(func=_cmd_tune)


def _tune_spec(args: argparse.Namespace):
    from quadmj.campaign.spec import RunOptions, parse_axis
    from quadmj.errors import InputError
    from quadmj.tasks import load_overrides
    from quadmj.tuning.space import default_space, load_space_file, parse_param
    from quadmj.tuning.study import TuneSpec

    overrides: dict = dict(load_overrides(args.config)) if args.config else {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set expects KEY=VALUE, got {item!r}")
        overrides[key.strip()] = value.strip()
    space = load_space_file(args.space) if args.space else default_space(args.controller)
    space = space.with_params([parse_param(t) for t in args.param or ()])
    run = RunOptions(
        plant=args.plant,
        rotor_limits=args.rotor_limits == "on",
        sim_duration=args.sim_duration,
        tol=args.tol,
        tol_window=args.tol_window,
    )
    return TuneSpec(
        task=args.task, controller=args.controller,
        axes=tuple(parse_axis(v) for v in args.vary or ()),
        train_samples=args.train_samples, val_samples=args.val_samples, seed=args.seed,
        val_seed=args.val_seed, perturb=args.perturb, mismatch=args.mismatch or "",
        noise=args.noise, run=run, overrides=overrides, space=space, sampler=args.sampler,
        pruner=args.pruner, batch=args.batch,
    )  # fmt: skip


def _cmd_tune(args: argparse.Namespace) -> int:
    from quadmj.campaign.executors import make_executor
    from quadmj.tuning.study import InProcess, tune

    spec = _tune_spec(args)
    out = args.out or f"runs/tune-{spec.controller}"
    if args.jobs == 1 and not (args.workers or args.scheduler):
        executor = InProcess()
    else:
        executor = make_executor(jobs=args.jobs, workers=args.workers, scheduler=args.scheduler)
    if not args.quiet and not args.json:
        print(f"tune {spec.describe()} on the {executor.describe()} -> {out}", file=sys.stderr)
    try:
        result = tune(
            spec, out, trials=args.trials, storage=args.storage, study_name=args.study_name,
            executor=executor, progress=_show_progress(args), plots=not args.no_plots,
        )  # fmt: skip
    except KeyboardInterrupt:
        print("quadmj tune: interrupted; finished trials are in the study, run the same command "
              "to resume", file=sys.stderr)  # fmt: skip
        return 130
    s = result.summary
    if args.json:
        print(json.dumps(_jsonable(s), indent=2))
    elif not args.quiet:
        t, w = s["trials"], s["wall_s"]
        print(
            f"{t['total']} trials ({t['ran_now']} now; {t['complete']} complete, {t['pruned']} "
            f"pruned, {t['fail']} failed), best #{s['best_trial']}; study {w['study_now']:.1f} s "
            f"now, validation {w['validation']:.1f} s"
        )
        rows = [
            (name, f"score {v['score']:.4g}; tracked {v['success_rate']:.0%}; RMS error p90 "
                   f"{_mm(v['error_p90'])}; effort {v['effort'] * 1e3:.1f} mN")
            for name, v in (("start", s["baseline"]), ("tuned", s["tuned"]))
        ]  # fmt: skip
        imp = s["improvement"]
        rows.append(("held-out", "improvement " + ("n/a" if imp is None else f"{imp:+.1%}")))
        _print_table(rows)
        print("tuned weights:")
        _print_table([(k, str(v)) for k, v in s["tuned_weights"].items()])
        print("files:")
        _print_table([(k, str(v)) for k, v in result.files.items()])
    return EXIT_OK


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    return _run(argv)[1]


#: Commands that start no process or thread and hold nothing open when they return: the
#: console script ends them without Python's teardown of the ~2000 modules they import
#: (numba's LLVM, matplotlib), which takes ~0.2 s after the work is done.
_QUICK_EXIT = frozenset({"optimize", "check-model"})


def entry() -> None:
    """The ``quadmj`` console script: ``main``, then the exit. Every file a command writes
    is complete (atomically in place) and its output flushed before it returns; a command
    of ``_QUICK_EXIT`` then leaves through ``os._exit``."""
    command, code = _run(None)
    if command in _QUICK_EXIT:
        import logging

        logging.shutdown()
        with contextlib.suppress(BrokenPipeError, ValueError):
            sys.stdout.flush()
        with contextlib.suppress(BrokenPipeError, ValueError):
            sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def _run(argv: Sequence[str] | None) -> tuple[str | None, int]:
    """(the command that ran, or None for --help and usage errors; its exit code)."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors
        return None, int(exc.code or 0)
    return args.command, _dispatch(args)


def _dispatch(args: argparse.Namespace) -> int:
    if args.command in ("track", "render"):
        # MuJoCo fixes its OpenGL backend at import: choose it first (egl when headless).
        from quadmj.render import select_gl_backend

        select_gl_backend()
    from quadmj.errors import InputError, RenderUnavailable

    try:
        return args.func(args)
    except (InputError, FileNotFoundError) as exc:
        print(f"quadmj {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except RenderUnavailable as exc:  # no OpenGL or no encoder: one line, no traceback
        print(f"quadmj {args.command}: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"quadmj {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    entry()
