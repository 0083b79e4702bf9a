"""The CLI in-process: the optimize command's files and every exit code."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from quadmj.cli import main

NPZ_KEYS = {"t", "x", "u", "x_ref", "u_ref", "x0", "dt", "Q", "R", "QT", "cost", "cost_history"}


def test_optimize_writes_documented_files(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["optimize", "--task", "2", "--duration", "3", "--out", str(out), "--quiet"])
    assert code == 0
    with np.load(out / "trajectory.npz") as z:
        assert NPZ_KEYS <= set(z.files)
        TT = 300
        assert z["x"].shape == (TT, 8) and z["u"].shape == (TT - 1, 2)
        assert z["x_ref"].shape == (TT, 8) and z["u_ref"].shape == (TT - 1, 2)
        assert z["Q"].shape == (8, 8) and float(z["dt"]) == 0.01
        assert z["cost_history"][-1] == pytest.approx(float(z["cost"]))
    summary = json.loads((out / "summary.json").read_text())
    assert {"task", "cost", "iterations", "status", "solve_time_s"} <= set(summary)
    assert summary["status"] == "converged" and summary["task"] == "2"
    for png in ("trajectory", "iterations", "armijo", "convergence"):
        assert (out / f"{png}.png").stat().st_size > 10_000
    assert not list(out.glob(".*partial*"))  # no temporary files left behind


@pytest.mark.parametrize(("extra", "code"), [([], 0), (["--set", "newton.max_iterations=0"], 1)])
def test_console_script_quick_exit_keeps_files_output_and_exit_code(tmp_path, extra, code):
    """The console script leaves optimize through os._exit: every file complete, the JSON
    on a pipe whole, the exit code kept."""
    import subprocess
    import sys

    out = tmp_path / "run"
    argv = ["optimize", "--task", "2", "--duration", "3", "--out", str(out), "--json", *extra]
    proc = subprocess.run(
        [sys.executable, "-c", "from quadmj.cli import entry; entry()", *argv],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == code, proc.stderr
    summary = json.loads(proc.stdout)
    assert json.loads((out / "summary.json").read_text())["cost"] == summary["cost"]
    with np.load(out / "trajectory.npz") as z:
        assert z["x"].shape == (300, 8)
    pngs = sorted(out.glob("*.png"))
    assert {"trajectory.png", "convergence.png"} <= {p.name for p in pngs}
    for png in pngs:
        assert png.read_bytes().endswith(b"IEND\xaeB`\x82")  # complete
    assert not list(out.glob(".*partial*"))


def test_optimize_json_and_exit_code_1_when_not_converged(tmp_path, capsys):
    args = [
        "optimize",
        "--task",
        "1",
        "--duration",
        "2",
        "--no-plots",
        "--json",
        "--out",
        str(tmp_path),
        "--set",
        "newton.max_iterations=1",
    ]
    assert main(args) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "max_iterations" and summary["iterations"] == 1


@pytest.mark.parametrize(
    "argv, message",
    [
        (["optimize", "--task", "9"], "unknown task '9'"),
        (["optimize", "--task", "2", "--dt", "-0.01"], "dt must be a positive"),
        (["optimize", "--task", "2", "--set", "dt"], "--set expects KEY=VALUE"),
        (["optimize", "--task", "2", "--set", "Q=1,2"], "Q must be 8 finite numbers"),
        (
            ["optimize", "--task", "2", "--config", "/nonexistent.toml"],
            "no such file (expected a TOML",
        ),
        (["optimize", "--task", "2", "--method", "magic"], "invalid choice"),
        (["track", "--horizon", "30"], "--horizon applies to --controller mpc only"),
        (["track", "--controller", "mpc", "--no-anti-windup"], "applies to --controller lqr"),
        (["optimize", "--set", "newton.foo=1"], "unknown setting 'newton.foo'"),
        (["render", "x.npz", "--out", "v.mp4"], "--out is a folder; for a video file use --video"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_usage_exits_2_with_one_line(argv, message, capsys, tmp_path):
    if "--out" not in argv and argv[0] == "optimize":
        argv = [*argv, "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_help_is_fast_and_lists_the_commands():
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "quadmj.cli", "--help"], capture_output=True, text=True, check=True
    )
    elapsed = time.perf_counter() - t0
    for command in ("check-model", "optimize"):
        assert command in proc.stdout
    # the parser imports neither numba nor mujoco (the floor is 0.5 s; allow CI noise)
    code = (
        "import sys, quadmj.cli as c; c._build_parser(); "
        "print(sorted(m for m in ('numba', 'mujoco', 'matplotlib', 'scipy') if m in sys.modules))"
    )
    mods = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert mods.stdout.strip() == "[]"
    assert elapsed < 2.0


def test_installed_package_finds_its_model(tmp_path):
    """From outside the checkout, quadmj (installed or editable) locates the shipped MJCF."""
    code = (
        "from quadmj.twin import default_model_path, load_model; "
        "p = default_model_path(); load_model(); print(p)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert proc.stdout.strip().endswith("quadrotor_load.xml")


def exit_code_of(summary: dict) -> int:
    """track exits 0 exactly when the run's verdict is 'tracked'."""
    assert summary["verdict"] in ("tracked", "offset", "diverged")
    return 0 if summary["verdict"] == "tracked" else 1


TRACK_NPZ = {"t", "x", "u", "x_opt", "u_opt"}
TRACK_SUMMARY = {
    "controller", "plant", "status", "final_error", "max_error", "rms_error", "verdict",
    "reasons", "rotor_max_thrust", "saturation_share", "max_box_excess", "swing_max",
    "swing_residual", "qp_failures", "deadline_misses", "plant_params", "model_check",
}  # fmt: skip


@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_track_writes_documented_files(tmp_path, controller, capsys):
    out = tmp_path / "track"
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "6",
        "--controller",
        controller,
        "--no-video",
        "--out",
        str(out),
        "--ic",
        "theta=0.1",
    ]
    code = main(argv)
    assert code == exit_code_of(json.loads((out / "summary.json").read_text()))
    table = capsys.readouterr().out
    assert "final position error" in table and str(out / "summary.json") in table
    with np.load(out / "closed_loop.npz") as z:
        assert TRACK_NPZ <= set(z.files)
        assert z["x"].shape == (600, 8) and z["u"].shape == (599, 2)
        assert z["x_opt"].shape == z["x"].shape and z["ic_errors"].shape == (1, 600, 8)
        np.testing.assert_allclose(z["x"][0, 2:4], z["x_opt"][0, 2:4] + [0.3, 0.25])
    summary = json.loads((out / "summary.json").read_text())
    assert TRACK_SUMMARY <= set(summary)
    assert summary["controller"] == controller and summary["plant"] == "mujoco"
    if controller == "mpc":
        assert {"p50", "p99", "max"} <= set(summary["solve_time_ms"])
    for png in ("tracking", "tracking_errors", "inputs"):
        assert (out / f"{png}.png").stat().st_size > 10_000


def test_track_json_on_the_model_plant_with_a_mismatch(tmp_path, capsys):
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "4",
        "--plant",
        "model",
        "--no-video",
        "--no-ics",
        "--json",
        "--out",
        str(tmp_path),
        "--mismatch",
        "load_mass=1.3",
        "--perturb",
        "theta=0.1",
    ]
    code = main(argv)
    summary = json.loads(capsys.readouterr().out)
    assert code == exit_code_of(summary)
    assert summary["plant"] == "model" and summary["perturbation"] == {"theta": 0.1}
    assert summary["mismatch"]["load_mass"] == 1.3


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--perturb", "alpha"], "NAME=VALUE"),
        (["--perturb", "gamma=1"], "unknown state 'gamma'"),
        (["--mismatch", "mass=2"], "unknown mismatch 'mass'"),
        (["--mismatch", "wind=3"], "air_density > 0"),
        (["--model", "/nonexistent/twin.xml"], "no such file"),
        (["--plant", "model", "--mismatch", "air_density=1.2"], "only in the MuJoCo plant"),
        (["--size", "640"], "WIDTHxHEIGHT"),
        (["--dt", "0"], "dt must be a positive"),
    ],
)
def test_track_bad_input_exits_2(tmp_path, extra, message, capsys):
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "2",
        "--no-video",
        "--no-ics",
        "--out",
        str(tmp_path),
        *extra,
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_track_exits_1_when_the_run_fails(tmp_path, capsys):
    # the optimization stops before converging: nothing to track
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "2",
        "--no-video",
        "--no-ics",
        "--out",
        str(tmp_path),
        "--set",
        "newton.max_iterations=0",
    ]
    assert main(argv) == 1
    assert "not found" in capsys.readouterr().err
    # the closed loop diverges: the start is beyond the divergence threshold
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "5",
        "--no-video",
        "--no-ics",
        "--out",
        str(tmp_path),
        "--plant",
        "model",
        "--perturb",
        "vy=150",
    ]
    assert main(argv) == 1


@pytest.mark.gl
def test_main_job_runs_in_process_with_a_video(tmp_path, monkeypatch, capsys):
    """`quadmj track --task 2` with its defaults, on a shortened task (and a small video)."""
    from quadmj import render

    ok, reason = render.gl_available()
    if not ok:
        pytest.skip(reason)
    monkeypatch.chdir(tmp_path)
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "3",
        "--no-ics",
        "--size",
        "160x120",
        "--fps",
        "10",
    ]
    code = main(argv)
    out = capsys.readouterr().out
    name = "task2_lqr_mujoco_no-ics-duration3"  # the run's name carries what differs
    video = tmp_path / "videos" / f"{name}.mp4"
    assert f"videos/{name}.mp4" in out
    info = render.probe_video(video)
    assert (info["width"], info["height"], info["frames"]) == (160, 120, 30)
    run_dir = tmp_path / "runs/track-task2-lqr-mujoco-no-ics-duration3"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert code == exit_code_of(summary)
    assert summary["files"]["video"] == f"videos/{name}.mp4"
    # the render command films the saved run again, and two runs side by side
    npz = run_dir / "closed_loop.npz"
    again = tmp_path / "again.mp4"
    assert (
        main(
            [
                "render",
                str(npz),
                "--video",
                str(again),
                "--size",
                "160x120",
                "--fps",
                "10",
                "--quiet",
            ]
        )
        == 0
    )
    assert render.probe_video(again)["frames"] == 30
    both = tmp_path / "both.mp4"
    assert (
        main(
            [
                "render",
                str(npz),
                str(npz),
                "--video",
                str(both),
                "--size",
                "160x120",
                "--fps",
                "10",
                "--quiet",
            ]
        )
        == 0
    )
    assert render.probe_video(both)["width"] == 320


def test_track_without_opengl_carries_on(tmp_path, monkeypatch, capsys):
    from quadmj import render

    def unavailable(*args, **kwargs):
        raise render.RenderUnavailable("video rendering is unavailable: no OpenGL (test)")

    monkeypatch.setattr(render, "render_video", unavailable)
    argv = [
        "track",
        "--task",
        "2",
        "--duration",
        "2",
        "--no-ics",
        "--out",
        str(tmp_path),
        "--video",
        str(tmp_path / "v.mp4"),
    ]
    code = main(argv)
    assert code == exit_code_of(json.loads((tmp_path / "summary.json").read_text()))
    captured = capsys.readouterr()
    assert "no OpenGL (test); no video written" in captured.err
    assert (tmp_path / "closed_loop.npz").exists() and not (tmp_path / "v.mp4").exists()
    assert "no OpenGL" in json.loads((tmp_path / "summary.json").read_text())["video_error"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["render", "/nonexistent/closed_loop.npz"], "no such file"),
        (["render", "BAD"], "cannot be read as an .npz archive"),
        (["render", "EMPTY"], "has no t, x array"),
        (["render", "GOOD", "--size", "161x120"], "even numbers"),
    ],
)
def test_render_bad_input_exits_2(tmp_path, argv, message, capsys):
    (tmp_path / "bad.npz").write_text("not a zip")
    np.savez(tmp_path / "empty.npz", y=np.zeros(3))
    np.savez(tmp_path / "good.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))
    names = {"BAD": "bad.npz", "EMPTY": "empty.npz", "GOOD": "good.npz"}
    argv = [str(tmp_path / names[a]) if a in names else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
