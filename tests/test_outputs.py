"""Outputs that do not collide: run names, the video beside the run, no silent overwrite."""

from __future__ import annotations

import json
import pathlib
import re

import pytest

from quadmj.cli import main
from quadmj.outputs import optimize_name, render_video_path, track_name, track_video_path
from quadmj.runs import TrackSettings
from quadmj.sim import Disturbance, Scenario
from quadmj.tasks import get_task
from quadmj.variants import Mismatch

README = (pathlib.Path(__file__).resolve().parent.parent / "README.md").read_text()


def _settings(**kw):
    scenario = {k: kw.pop(k) for k in ("perturb", "mismatch", "disturbances") if k in kw}
    return TrackSettings(scenario=Scenario(**scenario), **kw)


def test_names_carry_what_differs():
    t2 = get_task("2")
    assert track_name(t2, TrackSettings()) == "track-task2-lqr-mujoco"
    assert track_name(t2, TrackSettings(), video=True) == "task2_lqr_mujoco"
    lag = _settings(controller="mpc", mismatch=Mismatch(actuator_lag=0.02))
    assert track_name(t2, lag) == "track-task2-mpc-mujoco-actuator_lag0.02"
    names = {
        track_name(t2, s)
        for s in (
            TrackSettings(),
            _settings(mismatch=Mismatch(load_mass=1.3)),
            _settings(mismatch=Mismatch(load_mass=1.3), integral=False),
            _settings(mismatch=Mismatch(air_density=1.204, wind=2)),
            _settings(perturb={"theta": 0.1}, plant="model"),
            _settings(perturb={}),
            _settings(disturbances=(Disturbance.parse("impulse:load:fx=0.05,t=10"),)),
            TrackSettings(rotor_limits=False),
            lag,
        )
    }
    assert len(names) == 9
    for name in names:
        assert re.fullmatch(r"[A-Za-z0-9._-]+", name), name
    # task settings: short ones spelled out, long ones hashed, the registered task bare
    assert optimize_name(t2) == "optimize-task2"
    assert optimize_name(get_task("1", {"newton.method": "exact"})) == "optimize-task1-method-exact"
    long = get_task("2", {"Q": "1,2,3,4,5,6,7,8", "QT": "8,7,6,5,4,3,2,1", "dt": "0.02"})
    assert re.fullmatch(r"optimize-task2-set-[0-9a-f]{8}", optimize_name(long))
    assert optimize_name(long) != optimize_name(get_task("2", {"dt": "0.02"}))


def test_video_goes_beside_the_run_with_out():
    t2, st = get_task("2"), TrackSettings()
    assert track_video_path(t2, st, out=None, name=None) == pathlib.Path(
        "videos/task2_lqr_mujoco.mp4"
    )
    assert track_video_path(t2, st, out="runs/lag", name=None) == pathlib.Path(
        "runs/lag/task2_lqr_mujoco.mp4"
    )
    assert track_video_path(t2, st, out=None, name="mine") == pathlib.Path("videos/mine.mp4")
    assert render_video_path(["runs/a/closed_loop.npz"]) == pathlib.Path("runs/a/closed_loop.mp4")
    assert render_video_path(["runs/a/closed_loop.npz", "runs/b/closed_loop.npz"]) == (
        pathlib.Path("videos/a_vs_b.mp4")
    )
    assert render_video_path(["runs/a/closed_loop.npz"], out="v") == pathlib.Path(
        "v/closed_loop.mp4"
    )


def test_readme_track_examples_do_not_collide(tmp_path):
    """Every `quadmj track` example of the README writes its own folder and video (an
    example reading a --config written by another command, e.g. tune's tuned.toml, reads a
    stand-in with a [tracking] table)."""
    from quadmj.cli import _build_parser, _task_from_args, _track_settings

    stand_in = tmp_path / "tuned.toml"
    stand_in.write_text("[tracking]\nR = [1.0, 40.0]\n")
    parser = _build_parser()
    places = []
    text = re.sub(r"\\\n\s*", " ", README)  # join continued lines
    for line in re.findall(r"^quadmj (track [^#\n]*)", text, re.M):
        argv = line.split()
        if "[" in line:  # the synopsis
            continue
        argv = [
            str(stand_in) if a.endswith(".toml") and not pathlib.Path(a).exists() else a
            for a in argv
        ]
        args = parser.parse_args(argv)
        task, st = _task_from_args(args), _track_settings(args)
        out = args.out or f"runs/{args.name or track_name(task, st)}"
        video = args.video or track_video_path(task, st, out=args.out, name=args.name)
        places.append((out, str(video)))
    assert len(places) >= 4
    assert len({p for p, _ in places}) == len(places), places
    assert len({v for _, v in places}) == len(places), places


def test_cli_refuses_another_run_and_reruns_its_own(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    base = ["optimize", "--task", "2", "--duration", "3", "--no-plots", "--quiet"]
    assert main(base) == 0
    assert main(base) == 0  # the same command again replaces its own run
    first = json.loads((tmp_path / "runs/optimize-task2-duration3/summary.json").read_text())
    # another setting goes to another default folder ...
    assert main([*base, "--method", "exact"]) == 0
    assert (tmp_path / "runs/optimize-task2-duration3-method-exact/summary.json").is_file()
    # ... and into the same --out it is refused, with a hint, unless --force
    capsys.readouterr()
    out = ["--out", "runs/optimize-task2-duration3"]
    assert main([*base, "--method", "exact", *out]) == 2
    err = capsys.readouterr().err
    assert "holds a different run" in err and "--force" in err and "Traceback" not in err
    again = json.loads((tmp_path / "runs/optimize-task2-duration3/summary.json").read_text())
    assert again == first  # untouched
    assert main([*base, "--method", "exact", *out, "--force"]) == 0
    forced = json.loads((tmp_path / "runs/optimize-task2-duration3/summary.json").read_text())
    assert forced["method"] == "exact" and forced["run_id"] != first["run_id"]
    # --name chooses the folder
    assert main([*base, "--name", "mine"]) == 0
    assert (tmp_path / "runs/mine/trajectory.npz").is_file()
    # a folder of foreign files is not a quadmj run: refused too
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign/notes.txt").write_text("mine")
    assert main([*base, "--out", "foreign"]) == 2


def test_track_refuses_a_video_of_another_run(tmp_path, monkeypatch, capsys):
    """The video path is claimed with the folder: an existing file of another run is
    refused before anything is computed."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "v.mp4").write_bytes(b"someone else's video")
    argv = ["track", "--plant", "model", "--duration", "1", "--no-ics", "--quiet"]
    assert main([*argv, "--video", "v.mp4"]) == 2
    assert "v.mp4 exists and belongs to another run" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # refused before creating outputs
    assert (tmp_path / "v.mp4").read_bytes() == b"someone else's video"


@pytest.mark.parametrize(
    "extra, expected",
    [
        ([], "runs/track-task2-lqr-model-no-ics-duration1"),
        (
            ["--mismatch", "load_mass=1.3"],
            "runs/track-task2-lqr-model-load_mass1.3-no-ics-duration1",
        ),
    ],
)
def test_track_default_folders(tmp_path, monkeypatch, extra, expected):
    monkeypatch.chdir(tmp_path)
    argv = ["track", "--plant", "model", "--duration", "1", "--no-ics", "--quiet", "--no-video"]
    main([*argv, "--no-plots", *extra])
    summary = json.loads((tmp_path / expected / "summary.json").read_text())
    assert summary["run_id"] and not list((tmp_path / expected).glob("*.png"))


def test_a_folder_of_an_earlier_quadmj_is_matched_by_its_summary(tmp_path):
    """Before run identities, summary.json had no run_id: the same run is recognised by
    its recorded task, controller, plant, scenario and parameters; another one is not."""
    from quadmj.errors import InputError
    from quadmj.outputs import claim, run_identity
    from quadmj.runs import _legacy_identity

    task, st = get_task("2"), TrackSettings()
    old = tmp_path / "run"
    old.mkdir()
    summary = json.loads(json.dumps(_legacy_identity(task, st)))
    summary["files"] = {"video": str(tmp_path / "v.mp4")}
    (old / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "v.mp4").write_bytes(b"old video")
    ident = run_identity("track", task, st)
    legacy = _legacy_identity(task, st)
    assert claim(old, ident, files=(tmp_path / "v.mp4",), legacy=legacy) == old
    other = _settings(mismatch=Mismatch(load_mass=1.3))
    with pytest.raises(InputError, match="older quadmj"):
        claim(old, run_identity("track", task, other), legacy=_legacy_identity(task, other))
