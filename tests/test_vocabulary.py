"""One vocabulary across the commands, and every failure of the environment in one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from quadmj.cli import _build_parser, main


def _help(command: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-m", "quadmj.cli", command, "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    return " ".join(proc.stdout.split())


def test_the_same_options_mean_the_same_everywhere():
    parser = _build_parser()
    assert parser.parse_args(["optimize"]).task == parser.parse_args(["track"]).task == "2"
    for command in ("optimize", "track", "render"):
        text = _help(command)
        assert "--out DIR" in text and "--json" in text and "--quiet" in text, command
    for command in ("track", "render"):
        assert "--video FILE.mp4" in _help(command)
    for command in ("optimize", "track"):
        text = _help(command)
        assert "--no-plots" in text and "--name NAME" in text and "--force" in text
    assert "--quiet" in _help("check-model") and "--set params.NAME=VALUE" in _help("check-model")


def test_video_options_with_no_video_warn(tmp_path, capsys):
    argv = ["track", "--plant", "model", "--duration", "1", "--no-ics", "--quiet"]
    main([*argv, "--no-video", "--fps", "10", "--out", str(tmp_path), "--no-plots"])
    assert "warning: --fps ignored with --no-video" in capsys.readouterr().err


def test_clipped_duration_is_reported(tmp_path, capsys):
    argv = ["track", "--plant", "model", "--duration", "1", "--no-ics", "--quiet", "--no-video"]
    main([*argv, "--sim-duration", "5", "--out", str(tmp_path), "--no-plots"])
    err = capsys.readouterr().err
    assert "the trajectory lasts 0.99 s; simulating that, not 5 s" in err
    with np.load(tmp_path / "closed_loop.npz") as z:
        assert len(z["t"]) == 100  # 99 steps of the 1 s trajectory, not 500


def test_render_without_opengl_is_one_line(tmp_path, monkeypatch, capsys):
    from quadmj.render import backend

    monkeypatch.setattr(backend, "gl_available", lambda: (False, "no OpenGL here (test)"))
    np.savez(tmp_path / "good.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))
    assert main(["render", str(tmp_path / "good.npz")]) == 1
    err = capsys.readouterr().err
    assert err.strip() == ("quadmj render: video rendering is unavailable: no OpenGL here (test)")


def test_osmesa_failure_leaves_no_traceback(tmp_path):
    """With MUJOCO_GL=osmesa and no libOSMesa: one line, no 'Exception ignored in
    GLContext.__del__'; with libOSMesa it renders."""
    np.savez(tmp_path / "good.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    proc = subprocess.run(
        [sys.executable, "-m", "quadmj.cli", "render", "good.npz", "--size", "64x48", "--quiet"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr
    if proc.returncode:
        assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1
        assert "MUJOCO_GL=osmesa" in proc.stderr
    else:
        assert (tmp_path / "good.mp4").is_file()


def test_a_closed_pipe_ends_quietly():
    """`quadmj check-model | head -1`: no BrokenPipeError traceback, the check's exit code."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadmj.cli", "check-model", "--samples", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader has gone before the first line is written
    _, err = proc.communicate(timeout=120)
    assert b"Traceback" not in err and b"BrokenPipe" not in err and b"Exception" not in err
    assert proc.returncode == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["track", "--qp", "osqp", "--relinearize"],
            "--qp, --relinearize apply to --controller mpc",
        ),
        (["track", "--qp-budget", "0"], "--qp-budget applies to --controller mpc only"),
        (["check-model", "--set", "m=0.05"], "expects params.NAME=VALUE"),
        (["check-model", "--set", "params.mass=0.05"], "unknown setting 'params.mass'"),
        (["render", "a.npz", "--out", "d", "--video", "v.mp4"], "either --out DIR or --video"),
    ],
)
def test_more_bad_usage(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_render_json(tmp_path, capsys, monkeypatch):
    from quadmj import render

    ok, reason = render.gl_available()
    if not ok:
        pytest.skip(reason)
    np.savez(tmp_path / "good.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))
    code = main(["render", str(tmp_path / "good.npz"), "--size", "64x48", "--json", "--out",
                 str(tmp_path / "v")])  # fmt: skip
    assert code == 0
    info = json.loads(capsys.readouterr().out)
    assert info["video"] == str(tmp_path / "v" / "good.mp4")
    assert render.probe_video(info["video"])["width"] == 64
    # several files: videos/<folder1>_vs_<folder2>.mp4, the folder made
    monkeypatch.chdir(tmp_path)
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        np.savez(tmp_path / name / "closed_loop.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))
    argv = ["render", "a/closed_loop.npz", "b/closed_loop.npz", "--size", "64x48", "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["video"] == "videos/a_vs_b.mp4"
    assert render.probe_video(tmp_path / "videos/a_vs_b.mp4")["width"] == 128
