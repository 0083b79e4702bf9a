"""Headless video: frame timing, what the picture shows, atomic MP4 writing, errors.

GL tests (marker ``gl``) skip with the reason from ``gl_available()`` when no OpenGL
context can be made. Videos are read back with the ffmpeg binary itself (``probe_video``
and ``decode`` below), not with mediapy.read_video.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import pathlib
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from quadmj import render
from quadmj.errors import InputError
from quadmj.render import backend, scene
from quadmj.render import video as render_video_module
from quadmj.twin import load_model, load_spec
from quadmj.variants import Mismatch, make_variant

GL_OK, GL_REASON = render.gl_available()
requires_gl = pytest.mark.skipif(not GL_OK, reason=GL_REASON)

SMALL = render.VideoOptions(width=160, height=120, fps=15.0)
# The fixed wide view: the tests that project points through the model's "side" camera.
BARE = render.VideoOptions(
    width=320, height=240, fps=10.0, show_paths=False, overlay=False, camera="side"
)


def flight(duration: float = 1.0, dt: float = 0.01, start=(0.0, 0.0), end=(1.0, 0.5)):
    """t [N], x [N, 8]: a straight move from start to end with a swinging load."""
    t = np.arange(0.0, duration + dt / 2, dt)
    s = t / duration
    x = np.zeros((t.size, 8))
    x[:, 0] = start[0] + (end[0] - start[0]) * s
    x[:, 1] = start[1] + (end[1] - start[1]) * s
    x[:, 2] = 0.3 * np.sin(2 * np.pi * s)
    x[:, 3] = -0.1 * np.sin(2 * np.pi * s)
    return t, x


def hover(t: np.ndarray, p) -> np.ndarray:
    x = np.zeros((t.size, 8))
    x[:, :2] = p
    return x


def decode(path) -> np.ndarray:
    """All frames [K, H, W, 3] uint8 of a (small) video, decoded by the ffmpeg binary."""
    info = render.probe_video(path)
    raw = subprocess.run(
        [
            render.ffmpeg_exe(),
            "-v",
            "error",
            "-i",
            str(path),
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ],
        capture_output=True,
        check=True,
    ).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, info["height"], info["width"], 3)


def project(model, camera: str, points, width: int, height: int) -> np.ndarray:
    """Pixel (column, row) [K, 2] of world points [K, 3] through a fixed pinhole camera."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    R = data.cam_xmat[cam].reshape(3, 3)  # columns: camera right, up, back
    d = (np.atleast_2d(points) - data.cam_xpos[cam]) @ R
    focal = 0.5 * height / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    return np.column_stack(
        [width / 2 + focal * d[:, 0] / -d[:, 2], height / 2 - focal * d[:, 1] / -d[:, 2]]
    )


def one_frame(x, t=None, **kw) -> np.ndarray:
    t = np.array([0.0]) if t is None else t
    return next(iter(render.render_frames(np.atleast_2d(x), t=t, **kw)))


def colour_pixels(img: np.ndarray, rgba, tol: int = 40) -> np.ndarray:
    """(row, column) [K, 2] of the pixels within tol of a colour."""
    target = np.asarray(rgba[:3]) * 255
    close = np.all(np.abs(img.astype(int) - target) < tol, axis=2)
    return np.argwhere(close)


# ----------------------------------------------------------------------------------------
# Frame timing and options (no GL)
# ----------------------------------------------------------------------------------------


def test_frame_times_convention():
    ft = render.frame_times(np.linspace(0.0, 2.0, 201), 15)
    assert ft.size == 31  # floor(2 * 15) + 1: both ends
    assert ft[0] == 0.0 and ft[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(np.diff(ft), 1 / 15)
    # A duration that is not a whole number of frames: the last frame is before the end.
    ft = render.frame_times(np.array([0.0, 1.99]), 15)
    assert ft.size == 30 and ft[-1] == pytest.approx(29 / 15)
    # Round-off in the sample times does not lose the last frame (2.0 s as 20 x 0.1 s).
    t = np.cumsum(np.full(21, 0.1)) - 0.1
    assert t[-1] != 2.0 and render.frame_times(t, 30).size == 61
    assert np.all(render.frame_times(t, 30) <= t[-1])
    # Time starts at t[0]; one sample gives one frame.
    np.testing.assert_allclose(render.frame_times(np.array([5.0, 5.5]), 4), [5, 5.25, 5.5])
    assert render.frame_times(np.array([3.0]), 30).tolist() == [3.0]


@pytest.mark.parametrize("fps", [0, -1.0, float("nan"), "30"])
def test_frame_times_rejects_bad_fps(fps):
    with pytest.raises(InputError, match="fps must be a positive number"):
        render.frame_times(np.array([0.0, 1.0]), fps)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"width": 161}, r"VideoOptions\.width must be a positive even integer"),
        ({"height": 0}, r"VideoOptions\.height must be a positive even integer"),
        ({"width": 640.0}, r"VideoOptions\.width"),
        ({"fps": 0.0}, r"VideoOptions\.fps must be a positive number"),
        ({"camera": ""}, r"VideoOptions\.camera must be a camera name"),
        ({"shadows": 1}, r"VideoOptions\.shadows must be True or False"),
        ({"crf": 60}, r"VideoOptions\.crf must be a number in 0\.\.51"),
        ({"preset": "turbo"}, r"VideoOptions\.preset must be one of ultrafast"),
        ({"antialias": -1}, r"VideoOptions\.antialias"),
        ({"inset": 1}, r"VideoOptions\.inset must be True or False, got 1"),
        ({"inset_scale": 0}, r"VideoOptions\.inset_scale must be a number in \(0, 0\.5\] .*got 0"),
        ({"inset_scale": -0.3}, r"VideoOptions\.inset_scale must be a number in \(0, 0\.5\]"),
        ({"inset_scale": 0.6}, r"VideoOptions\.inset_scale .*got 0\.6"),
        ({"inset_scale": float("nan")}, r"VideoOptions\.inset_scale .*got nan"),
        ({"inset_scale": "0.3"}, r"VideoOptions\.inset_scale .*got '0\.3'"),
        ({"inset_scale": True}, r"VideoOptions\.inset_scale"),
    ],
)
def test_video_options_are_validated(kwargs, message):
    with pytest.raises(InputError, match=message):
        render.VideoOptions(**kwargs)


def test_video_options_are_frozen_and_keyword_only():
    opts = render.VideoOptions()
    assert opts.shadows is False  # the default that keeps a 30 s video under 10 s here
    assert opts.inset is True and opts.inset_scale == 0.3
    assert render.VideoOptions(inset_scale=0.5).inset_scale == 0.5  # the largest allowed
    with pytest.raises(AttributeError):
        opts.fps = 10.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        render.VideoOptions(640, 480)  # type: ignore[misc]


# ----------------------------------------------------------------------------------------
# Bad input (checked before any GL is needed)
# ----------------------------------------------------------------------------------------

T, X = flight()
NO_JOINTS = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><camera name='side'/><geom size='0.1'/></worldbody></mujoco>"
)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"x": X[:, :7]}, r"x must be an array \[N, 8\] of states .* got shape \(101, 7\)"),
        ({"x": X[0]}, r"x must be an array \[N, 8\]"),
        ({"t": T[:-1]}, r"t must be an array \[N\] = \[101\] of times \[s\], got shape \(100,\)"),
        ({"t": T[::-1]}, r"t must be strictly increasing, got t\[0\] = 1 and t\[1\] = 0\.99"),
        ({"t": np.where(T == T[5], np.nan, T)}, r"t must be finite, .* index 5"),
        ({"x": np.where(np.arange(101)[:, None] == 7, np.inf, X)}, r"x must be finite, .* 7"),
        ({"x_ref": X[:50]}, r"x_ref must be an array \[N, 8\] = \[101, 8\] like x"),
        ({"x_opt": X[:, :2]}, r"x_opt must be an array \[N, 8\]"),
        ({"x": "states"}, r"x must be a numeric array, got str"),
        ({"labels": ["LQR"]}, r"labels must be a dict"),
        ({"model": NO_JOINTS}, r"the model has no joint named 'xp'"),
        ({"model": "quadrotor_load.xml"}, r"model must be a mujoco\.MjModel or None, got str"),
        (
            {"options": render.VideoOptions(camera="top")},
            r"no camera named 'top' \(it has: side, track\)",
        ),
        ({"options": {"fps": 10}}, r"options must be a VideoOptions, got dict"),
    ],
)
def test_render_frames_rejects_bad_input(kwargs, message):
    args = {"x": X, "t": T, **kwargs}
    x = args.pop("x")
    with pytest.raises(InputError, match=message):
        render.render_frames(x, **args)


def test_bad_output_paths(tmp_path, monkeypatch):
    with pytest.raises(InputError, match=r"output directory .*missing.* does not exist"):
        render.render_video(tmp_path / "missing" / "a.mp4", X, t=T, options=SMALL)
    with pytest.raises(InputError, match=r"must end in \.mp4"):
        render.render_video(tmp_path / "a.avi", X, t=T, options=SMALL)
    (tmp_path / "dir.mp4").mkdir()
    with pytest.raises(InputError, match=r"is a directory"):
        render.render_video(tmp_path / "dir.mp4", X, t=T, options=SMALL)
    # Permissions do not bind root, so the "not writable" branch is forced here.
    monkeypatch.setattr(render_video_module.os, "access", lambda *args, **kwargs: False)
    with pytest.raises(InputError, match=r"output directory .* is not writable"):
        render.render_video(tmp_path / "a.mp4", X, t=T, options=SMALL)


def test_no_opengl_raises_render_unavailable(monkeypatch):
    monkeypatch.setattr(backend, "_gl_status", (False, "no DISPLAY, no usable EGL"))
    with pytest.raises(render.RenderUnavailable) as err:
        render.render_frames(X, t=T, options=SMALL)
    message = str(err.value)
    assert "\n" not in message
    assert message == "video rendering is unavailable: no DISPLAY, no usable EGL"


def test_gl_available_is_cached():
    assert render.gl_available() is render.gl_available()
    ok, reason = render.gl_available()
    assert isinstance(ok, bool) and reason


@pytest.mark.parametrize(
    ("env", "expected"),
    [({"MUJOCO_GL": "osmesa"}, "osmesa"), ({}, "egl")],
)
def test_select_gl_backend_in_a_fresh_process(env, expected):
    if expected == "egl" and not (GL_OK and os.environ.get("MUJOCO_GL") == "egl"):
        pytest.skip("EGL is not this machine's backend")
    clean = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    code = (
        "import os, sys; from quadmj import render; "
        "assert 'mujoco' not in sys.modules; "
        "print(render.select_gl_backend(), os.environ.get('MUJOCO_GL'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env={**clean, **env}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [expected, expected]  # chosen, and set for mujoco


# ----------------------------------------------------------------------------------------
# Encoding (ffmpeg, no GL)
# ----------------------------------------------------------------------------------------


def synthetic_frames(n: int, h: int = 48, w: int = 64):
    for k in range(n):
        img = np.full((h, w, 3), 40, np.uint8)
        img[:, (k * 3) % w] = 250  # a moving bar
        yield img


def test_write_video_encodes_h264_mp4(tmp_path):
    out = render.write_video(tmp_path / "bars.mp4", synthetic_frames(12), fps=12.0)
    assert out == tmp_path / "bars.mp4"
    info = render.probe_video(out)
    assert info == {
        "width": 64, "height": 48, "fps": 12.0, "frames": 12, "codec": "h264",
        "pix_fmt": "yuv420p",
    }  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bars.mp4"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_interrupted_write_leaves_no_file(tmp_path, exc):
    def frames():
        yield from synthetic_frames(5)
        raise exc("stop")

    with pytest.raises(exc):
        render.write_video(tmp_path / "cut.mp4", frames(), fps=10.0)
    assert list(tmp_path.iterdir()) == []  # neither the video nor its .partial file


def test_threaded_write_gives_the_file_of_the_plain_write(tmp_path):
    """``fresh=True`` (a thread writes each frame to ffmpeg while the next is made) encodes
    the same frames in the same order: the same file, byte for byte."""
    plain = render.write_video(tmp_path / "plain.mp4", synthetic_frames(40), fps=12.0)
    threaded = render.write_video(
        tmp_path / "threaded.mp4", synthetic_frames(40), fps=12.0, fresh=True
    )
    assert render.probe_video(threaded)["frames"] == 40
    assert threaded.read_bytes() == plain.read_bytes()


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_interrupted_threaded_write_leaves_no_file(tmp_path, exc):
    def frames():
        yield from synthetic_frames(5)
        raise exc("stop")

    with pytest.raises(exc):
        render.write_video(tmp_path / "cut.mp4", frames(), fps=10.0, fresh=True)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_keeps_the_previous_video(tmp_path):
    old = render.write_video(tmp_path / "v.mp4", synthetic_frames(3), fps=10.0)
    before = old.read_bytes()

    def frames():
        yield from synthetic_frames(4)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        render.write_video(old, frames(), fps=10.0)
    assert old.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]


def test_write_video_rejects_bad_frames(tmp_path):
    with pytest.raises(InputError, match="got no frames"):
        render.write_video(tmp_path / "a.mp4", iter([]), fps=10.0)
    with pytest.raises(InputError, match=r"even sizes for yuv420p, got 63x48"):
        render.write_video(tmp_path / "a.mp4", synthetic_frames(2, w=63), fps=10.0)
    with pytest.raises(InputError, match=r"uint8 arrays \[H, W, 3\], got float64"):
        render.write_video(tmp_path / "a.mp4", [np.zeros((4, 4, 3))], fps=10.0)
    with pytest.raises(ValueError, match="do not match"):  # mediapy: a frame of another size
        render.write_video(
            tmp_path / "a.mp4", [*synthetic_frames(2), *synthetic_frames(1, h=32)], fps=10.0
        )
    assert list(tmp_path.iterdir()) == []


def test_probe_video_rejects_non_videos(tmp_path):
    (tmp_path / "x.mp4").write_bytes(b"not a video")
    with pytest.raises(InputError, match="no readable video stream"):
        render.probe_video(tmp_path / "x.mp4")
    with pytest.raises(InputError, match="no video file"):
        render.probe_video(tmp_path / "none.mp4")


# ----------------------------------------------------------------------------------------
# Rendering (GL)
# ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def twin_model():
    return load_model()


@pytest.mark.gl
@requires_gl
def test_rendered_video_has_expected_frames_size_and_fps(tmp_path):
    t, x = flight(duration=1.2)
    calls = []
    out = render.render_video(
        tmp_path / "flight.mp4",
        x,
        t=t,
        x_ref=hover(t, (1.0, 0.5)),
        x_opt=x,
        labels={"controller": "LQR", "plant": "MuJoCo"},
        options=SMALL,
        progress=lambda k, n: calls.append((k, n)),
    )
    n = render.frame_times(t, SMALL.fps).size
    assert n == 19  # floor(1.2 * 15) + 1
    assert render.probe_video(out) == {
        "width": 160, "height": 120, "fps": 15.0, "frames": n, "codec": "h264",
        "pix_fmt": "yuv420p",
    }  # fmt: skip
    assert calls == [(k, n) for k in range(1, n + 1)]
    frames = decode(out)
    assert frames.shape == (n, 120, 160, 3)
    assert np.abs(frames[0].astype(int) - frames[-1]).mean() > 0.5  # the drone moved


@pytest.mark.gl
@requires_gl
def test_frames_follow_simulation_time_not_samples(twin_model):
    t, x = flight(duration=1.0, dt=0.002)  # 501 physics samples
    frames = list(render.render_frames(x, t=t, options=BARE))
    assert len(frames) == 11  # at 10 fps
    assert all(f.shape == (240, 320, 3) and f.dtype == np.uint8 for f in frames)
    diffs = [np.abs(a.astype(int) - b).sum() for a, b in itertools.pairwise(frames)]
    assert min(diffs) > 0  # every frame shows a new state
    # Frame 5 shows t = 0.5 s: the same picture as the state at 0.5 s rendered alone.
    alone = one_frame(x[250], options=BARE, model=twin_model)
    np.testing.assert_array_equal(frames[5], alone)


@pytest.mark.gl
@requires_gl
@pytest.mark.parametrize("p", [(0.0, 0.0), (2.0, 1.0), (1.0, -0.2)])
def test_drone_is_where_the_camera_projects_it(twin_model, p):
    W, H = BARE.width, BARE.height
    state = np.zeros(8)
    state[:2] = p
    away = np.zeros(8)
    away[:2] = (40.0, 30.0)  # far out of the view
    with_drone = one_frame(state, options=BARE, model=twin_model).astype(int)
    without = one_frame(away, options=BARE, model=twin_model).astype(int)
    changed = np.argwhere(np.abs(with_drone - without).sum(axis=2) > 30)  # (row, col)
    assert len(changed) > 20, "the drone is not visible"
    col, row = project(twin_model, "side", [p[0], 0.0, p[1]], W, H)[0]
    assert 0 <= col < W and 0 <= row < H, "the side camera does not frame this point"
    # The drone body (0.1 m wide, ~12 px here) and its load (0.2 m below) are the change.
    load_col, load_row = project(twin_model, "side", [p[0], 0.0, p[1] - 0.2], W, H)[0]
    near_drone = np.hypot(changed[:, 1] - col, changed[:, 0] - row) < 12
    near_load = np.hypot(changed[:, 1] - load_col, changed[:, 0] - load_row) < 6
    near_link = (
        (np.abs(changed[:, 1] - col) < 5) & (changed[:, 0] > row) & (changed[:, 0] < load_row + 6)
    )
    assert np.mean(near_drone | near_load | near_link) > 0.95
    assert near_drone.sum() > 10 and near_load.sum() > 3


@pytest.mark.gl
@requires_gl
def test_paths_and_target_marker_are_drawn(twin_model):
    t, x = flight(duration=1.0)
    target = (1.6, 0.8)  # the reference hovers away from the flight
    opts = render.VideoOptions(
        width=320, height=240, fps=10.0, overlay=False, inset=False, camera="side"
    )
    plain = one_frame(x[:1], t=t[:1], options=opts, model=twin_model)
    kw = {"options": opts, "model": twin_model}
    drawn = next(iter(render.render_frames(x, t=t, x_ref=hover(t, target), x_opt=x, **kw)))
    assert colour_pixels(plain, scene._RGBA_REF).size == 0
    assert colour_pixels(plain, scene._RGBA_OPT).size == 0
    # The reference is a point: its only magenta is the marker ring, centred on the target.
    ring = colour_pixels(drawn, scene._RGBA_REF)
    assert len(ring) > 20
    col, row = project(twin_model, "side", [target[0], 0.0, target[1]], 320, 240)[0]
    assert abs(ring[:, 1].mean() - col) < 2 and abs(ring[:, 0].mean() - row) < 2
    # The optimal path runs along the whole flight: green from its start to its end.
    green = colour_pixels(drawn, scene._RGBA_OPT)
    ends = project(twin_model, "side", [[0.0, 0.0, 0.0], [1.0, 0.0, 0.5]], 320, 240)
    assert green[:, 1].min() < ends[0, 0] + 4 and green[:, 1].max() > ends[1, 0] - 4


@pytest.mark.gl
@requires_gl
def test_overlay_draws_text_box_and_legend(twin_model):
    t, x = flight(duration=1.0)
    base = render.VideoOptions(width=320, height=240, fps=10.0)
    kw = {"t": t, "x_ref": x, "x_opt": x, "model": twin_model, "labels": {"controller": "MPC"}}
    on = next(iter(render.render_frames(x, options=base, **kw))).astype(int)
    off_opts = render.VideoOptions(width=320, height=240, fps=10.0, overlay=False)
    off = next(iter(render.render_frames(x, options=off_opts, **kw))).astype(int)
    diff = np.abs(on - off).sum(axis=2) > 30
    assert diff[:40, :120].mean() > 0.2  # the text box, top left
    assert diff[-40:, -100:].mean() > 0.2  # the legend, bottom right
    assert diff[90:150, :180].mean() == 0  # nothing between them


@pytest.mark.gl
@requires_gl
def test_interrupted_render_leaves_no_file(tmp_path):
    t, x = flight(duration=1.0)

    def stop(k, n):
        if k == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        render.render_video(tmp_path / "cut.mp4", x, t=t, options=SMALL, progress=stop)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.gl
@requires_gl
def test_side_by_side_combines_panels_and_holds_the_shorter(tmp_path):
    t1, x1 = flight(duration=1.0)
    t2, x2 = flight(duration=0.5, end=(0.5, 0.25))
    longer_link = make_variant(Mismatch(link_length=1.5))
    runs = [
        {"x": x1, "t": t1, "x_ref": x1, "labels": {"controller": "LQR"}},
        {"x": x2, "t": t2, "x_opt": x2, "labels": {"plant": "long link"}, "model": longer_link},
    ]
    opts = render.VideoOptions(width=160, height=120, fps=10.0)
    out = render.render_side_by_side(tmp_path / "sbs.mp4", runs, options=opts)
    info = render.probe_video(out)
    assert (info["width"], info["height"], info["frames"]) == (320, 120, 11)
    frames = decode(out).astype(int)
    left, right = frames[:, :, :160], frames[:, :, 160:]
    assert np.abs(left[-1] - left[5]).mean() > 0.5  # the 1 s flight still moves
    assert np.abs(right[-1] - right[5]).mean() < 0.5  # the 0.5 s flight holds its last frame
    assert np.abs(right[5] - right[0]).mean() > 0.5


def test_side_by_side_rejects_bad_runs(tmp_path):
    with pytest.raises(InputError, match="non-empty sequence"):
        render.render_side_by_side(tmp_path / "a.mp4", [], options=SMALL)
    with pytest.raises(InputError, match=r"runs\[0\] has unknown keys \['xref'\]"):
        render.render_side_by_side(tmp_path / "a.mp4", [{"x": X, "t": T, "xref": X}])
    with pytest.raises(InputError, match=r"runs\[1\]: t must be strictly increasing"):
        render.render_side_by_side(
            tmp_path / "a.mp4", [{"x": X, "t": T}, {"x": X, "t": T[::-1]}], options=SMALL
        )
    assert list(pathlib.Path(tmp_path).iterdir()) == []


# ----------------------------------------------------------------------------------------
# The close-up inset (GL)
# ----------------------------------------------------------------------------------------

NO_INSET = dataclasses.replace(BARE, inset=False)


def changed_box(a: np.ndarray, b: np.ndarray) -> tuple[int, int, int, int]:
    """(top, left, bottom, right) rows and columns, inclusive, of the pixels where a != b."""
    rows, cols = np.nonzero(np.any(a != b, axis=2))
    assert rows.size, "the frames are identical"
    return int(rows.min()), int(cols.min()), int(rows.max()), int(cols.max())


def state_at(p, alpha: float = 0.0, theta: float = 0.0) -> np.ndarray:
    x = np.zeros(8)
    x[:4] = (*p, alpha, theta)
    return x


@pytest.mark.gl
@requires_gl
def test_inset_is_a_bordered_close_up_that_changes_nothing_else(twin_model):
    W, H = BARE.width, BARE.height
    state = state_at((1.0, 0.5), alpha=0.3)
    on = one_frame(state, options=BARE, model=twin_model)
    off = one_frame(state, options=NO_INSET, model=twin_model)
    top, left, bottom, right = changed_box(on, off)
    # inset_scale of the frame in each dimension, plus a 1 px border (at 320 px wide) ...
    w, h = round(BARE.inset_scale * W), round(BARE.inset_scale * H)
    assert (bottom - top + 1, right - left + 1) == (h + 2, w + 2)
    # ... at the bottom right when there is no legend, a small margin from the edges ...
    assert 0 < H - 1 - bottom <= 10 and 0 < W - 1 - right <= 10
    # ... and nothing else differs: inset=False is the plain frame.
    outside = np.ones((H, W), bool)
    outside[top : bottom + 1, left : right + 1] = False
    np.testing.assert_array_equal(on[outside], off[outside])
    border = np.concatenate([on[top, left : right + 1], on[top : bottom + 1, left]])
    assert np.all(np.abs(border.astype(int) - np.array(scene._RGBA_BORDER[:3]) * 255) <= 2)


@pytest.mark.gl
@requires_gl
def test_inset_sits_left_of_the_legend(twin_model):
    t, x = flight(duration=1.0)
    base = render.VideoOptions(width=320, height=240, fps=10.0, inset=False)
    kw = {"t": t, "x_opt": x, "model": twin_model}

    def first(**changes):
        opts = dataclasses.replace(base, **changes)
        return next(iter(render.render_frames(x, options=opts, **kw)))

    overlay = np.any(first() != first(overlay=False), axis=2)  # the text box and the legend
    legend_left = np.nonzero(overlay[120:])[1].min()  # the legend: the overlay's bottom half
    ltop, lleft, lbottom, lright = changed_box(first(inset=True), first())
    assert lright < legend_left  # beside the legend, not under it
    assert lbottom > 240 - 12  # at the bottom
    assert lleft > 100  # away from the bottom left corner, where the flights start


@pytest.mark.gl
@requires_gl
@pytest.mark.parametrize("alpha", [0.0, 0.4])
def test_inset_shows_drone_and_load_where_the_track_camera_projects_them(twin_model, alpha):
    state = state_at((0.6, 0.3), alpha=alpha, theta=-0.2)
    on = one_frame(state, options=BARE, model=twin_model)
    top, left, bottom, right = changed_box(on, one_frame(state, options=NO_INSET, model=twin_model))
    inner = on[top + 1 : bottom, left + 1 : right].astype(int)  # inside the 1 px border
    h, w = inner.shape[:2]
    backdrop = np.median(inner.reshape(-1, 3), axis=0)  # the sky's colour fills most of it
    drawn = np.argwhere(np.abs(inner - backdrop).sum(axis=2) > 30)  # (row, col)
    # The track camera keeps its offset from the drone: project at qpos0, drone at 0.
    L = 0.2
    col, row = project(twin_model, "track", [0.0, 0.0, 0.0], w, h)[0]
    load_col, load_row = project(
        twin_model, "track", [L * np.sin(alpha), 0.0, -L * np.cos(alpha)], w, h
    )[0]
    scale = h / 0.3  # px per m, roughly: the inset frames about 0.3 m in height
    near_drone = np.hypot(drawn[:, 1] - col, drawn[:, 0] - row) < 0.09 * scale
    near_load = np.hypot(drawn[:, 1] - load_col, drawn[:, 0] - load_row) < 0.025 * scale
    a, b = np.array([col, row]), np.array([load_col, load_row])
    s = np.clip((drawn[:, ::-1] - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    near_link = np.linalg.norm(drawn[:, ::-1] - (a + s[:, None] * (b - a)), axis=1) < 3
    assert np.mean(near_drone | near_load | near_link) > 0.97
    assert near_drone.sum() > 40 and near_load.sum() > 15
    # The load is drawn large enough to see: its ~0.03 m sphere spans several pixels.
    assert near_load.sum() > (0.012 * scale) ** 2 * np.pi * 0.6


@pytest.mark.gl
@requires_gl
def test_inset_follows_the_drone(twin_model):
    at_start = one_frame(state_at((0.0, 0.0)), options=BARE, model=twin_model)
    at_end = one_frame(state_at((2.0, 1.0)), options=BARE, model=twin_model)
    off = one_frame(state_at((0.0, 0.0)), options=NO_INSET, model=twin_model)
    top, left, bottom, right = changed_box(at_start, off)
    box = (slice(top, bottom + 1), slice(left, right + 1))
    # The main view moved, the close-up (camera, lights, backdrop, no floor) did not.
    assert np.any(at_start != at_end)
    np.testing.assert_array_equal(at_start[box], at_end[box])


@pytest.mark.gl
@requires_gl
def test_inset_shows_target_rings_but_not_paths(twin_model):
    t, x = flight(duration=1.0)
    opts = render.VideoOptions(width=320, height=240, fps=10.0, overlay=False, camera="side")
    kw = {"t": t, "model": twin_model}
    shown = next(iter(render.render_frames(x, x_opt=x, options=opts, **kw)))
    bare = next(
        iter(render.render_frames(x, options=dataclasses.replace(opts, show_paths=False), **kw))
    )
    top, left, bottom, right = changed_box(
        bare,
        next(iter(render.render_frames(x, options=dataclasses.replace(BARE, inset=False), **kw))),
    )
    inset = (slice(top, bottom + 1), slice(left, right + 1))
    green = colour_pixels(shown[inset], scene._RGBA_OPT)
    assert len(green) > 20  # the optimal target's ring, around the drone
    # The ring is centred on the drone (x_opt = x) and the path is not drawn: every green
    # pixel lies within the ring's radius (0.03 m, ~7 px here) of its centre.
    centre = green.mean(axis=0)
    assert np.all(np.hypot(*(green - centre).T) < 12)


@pytest.mark.gl
@requires_gl
def test_inset_is_skipped_without_a_track_camera_or_when_filming_with_it(twin_model):
    spec = load_spec()
    spec.delete(spec.camera("track"))
    no_track = spec.compile()
    state = state_at((1.0, 0.5), alpha=0.3)
    off = one_frame(state, options=NO_INSET, model=twin_model)
    np.testing.assert_array_equal(one_frame(state, options=BARE, model=no_track), off)
    # Filmed by the track camera itself, an inset would repeat the frame: none is drawn.
    tracked = dataclasses.replace(BARE, camera="track")
    np.testing.assert_array_equal(
        one_frame(state, options=tracked, model=twin_model),
        one_frame(state, options=dataclasses.replace(tracked, inset=False), model=twin_model),
    )


@pytest.mark.gl
@requires_gl
def test_inset_scale_sets_its_size(twin_model):
    state = state_at((1.0, 0.5))
    off = one_frame(state, options=NO_INSET, model=twin_model)
    for scale in (0.2, 0.45):
        on = one_frame(
            state, options=dataclasses.replace(BARE, inset_scale=scale), model=twin_model
        )
        top, left, bottom, right = changed_box(on, off)
        assert (bottom - top + 1, right - left + 1) == (
            round(scale * 240) + 2,
            round(scale * 320) + 2,
        )


@pytest.mark.gl
@requires_gl
def test_side_by_side_panels_each_get_their_own_inset(tmp_path, monkeypatch):
    t1, x1 = flight(duration=0.3)
    t2, x2 = flight(duration=0.3, end=(0.5, 0.25))
    longer_link = make_variant(Mismatch(link_length=1.5))
    runs = [{"x": x1, "t": t1, "x_ref": x1}, {"x": x2, "t": t2, "model": longer_link}]
    opts = render.VideoOptions(width=320, height=240, fps=10.0)
    frames: list[np.ndarray] = []

    def capture(path, frame_iter, *, fps=None, options=None, fresh=False):
        frames.extend(frame_iter)
        return path

    monkeypatch.setattr(render.frames, "write_video", capture)
    render.render_side_by_side(tmp_path / "sbs.mp4", runs, options=opts)
    assert len(frames) == 4
    for i, run in enumerate(runs):
        kw = {"t": run["t"], "x_ref": run.get("x_ref"), "model": run.get("model")}
        alone = list(render.render_frames(run["x"], options=opts, **kw))
        no_inset = next(
            iter(
                render.render_frames(run["x"], options=dataclasses.replace(opts, inset=False), **kw)
            )
        )
        panels = [f[:, 320 * i : 320 * (i + 1)] for f in frames]
        for panel, single in zip(panels, alone, strict=True):
            np.testing.assert_array_equal(panel, single)  # the panel is the flight's own frame
        top, left, bottom, right = changed_box(panels[0], no_inset)  # with its inset
        assert bottom > 240 - 12 and right - left + 1 == 96 + 2


# ----------------------------------------------------------------------------------------
# Saturated rotors and the verdict (issue #8)
# ----------------------------------------------------------------------------------------


def test_inputs_and_rotor_limit_are_checked():
    t, x = flight(duration=0.2)
    with pytest.raises(InputError, match=r"u must be the applied inputs \[N-1, 2\]"):
        render.render_frames(x, t=t, u=np.zeros((3, 2)), options=SMALL)
    with pytest.raises(InputError, match="rotor_max must be a positive thrust"):
        render.render_frames(x, t=t, u=np.zeros((len(t) - 1, 2)), rotor_max=-1.0, options=SMALL)


@pytest.mark.gl
@requires_gl
def test_a_saturated_rotor_is_red_in_the_decoded_video(tmp_path):
    """Left rotor thrust Fl = (Fs - Fd) / 2 at 0 in the second half only: red pixels appear
    then, left of the drone's centre (the track camera keeps the drone mid-frame)."""
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    x = hover(t, (0.5, 0.3))
    u = np.tile([0.667, 0.0], (len(t) - 1, 1))  # Fl = Fr = 0.33 N
    u[len(u) // 2 :, 1] = 0.667  # Fl = 0, Fr = 0.667 N
    opts = render.VideoOptions(
        width=320, height=240, fps=10.0, camera="track", show_paths=False, overlay=False
    )
    path = render.render_video(tmp_path / "sat.mp4", x, t=t, u=u, rotor_max=1.0, options=opts)
    frames = decode(path)
    red = scene._RGBA_SATURATED
    assert colour_pixels(frames[0], red, tol=60).size == 0
    last = colour_pixels(frames[-1], red, tol=60)
    assert len(last) > 20
    assert np.all(last[:, 1] < 160)  # the left rotor only
    unlimited = next(iter(render.render_frames(x, t=t, u=u, options=opts)))  # no rotor_max
    late = list(render.render_frames(x, t=t, u=u, options=opts))[-1]
    assert colour_pixels(unlimited, red).size == 0 and colour_pixels(late, red).size == 0


@pytest.mark.gl
@requires_gl
def test_the_verdict_is_coloured_in_the_overlay():
    from quadmj.render.overlay import RGB_BAD, RGB_GOOD

    t, x = flight(duration=0.1)
    opts = render.VideoOptions(width=320, height=240, fps=10.0, inset=False, show_paths=False)
    good = next(iter(render.render_frames(x, t=t, labels={"verdict": "tracked"}, options=opts)))
    bad = next(iter(render.render_frames(x, t=t, labels={"verdict": "diverged"}, options=opts)))
    box = (slice(0, 80), slice(0, 200))  # the text box, top left
    assert colour_pixels(good[box], RGB_GOOD, tol=30).size > 0
    assert colour_pixels(good[box], RGB_BAD, tol=30).size == 0
    assert colour_pixels(bad[box], RGB_BAD, tol=30).size > 0


def test_speed_and_window_choose_the_frame_times():
    t = np.linspace(0.0, 10.0, 1001)
    np.testing.assert_allclose(render.frame_times(t, 10, speed=2.0)[:3], [0.0, 0.2, 0.4])
    assert render.frame_times(t, 10, speed=2.0).size == 51
    ft = render.frame_times(t, 10, window=(2.0, 3.0))
    assert ft[0] == 2.0 and ft[-1] == 3.0 and ft.size == 11
    assert render.frame_times(t, 10, window=(-5.0, 0.5)).size == 6  # clipped to the flight
    with pytest.raises(InputError, match="outside the flight"):
        render.frame_times(t, 10, window=(20.0, 30.0))
    with pytest.raises(InputError, match="window must be"):
        render.VideoOptions(window=(3.0, 2.0))
    with pytest.raises(InputError, match="speed must be"):
        render.VideoOptions(speed=0)


@pytest.mark.gl
@requires_gl
def test_thrust_arrows_grow_with_the_thrust():
    t = np.arange(0.0, 0.2 + 1e-9, 0.01)
    x = hover(t, (0.5, 0.3))
    opts = render.VideoOptions(
        width=320, height=240, fps=10.0, camera="track", show_paths=False, overlay=False
    )
    orange = scene._RGBA_THRUST

    def arrow_pixels(thrust):
        u = np.tile([2 * thrust, 0.0], (len(t) - 1, 1))
        return len(
            colour_pixels(next(iter(render.render_frames(x, t=t, u=u, options=opts))), orange)
        )

    none = len(colour_pixels(next(iter(render.render_frames(x, t=t, options=opts))), orange))
    assert none + 20 < arrow_pixels(0.1) < arrow_pixels(0.3)  # the drone has some orange too


@pytest.mark.parametrize("fresh", [False, True])
def test_a_failing_encoder_is_one_error_and_no_file(tmp_path, monkeypatch, fresh):
    """ffmpeg stops at once (an unknown option): the writes meet a broken pipe, threaded
    or not, and the error says what ffmpeg said; nothing is left behind."""
    monkeypatch.setattr(render_video_module, "_encoder_args", lambda *a: ["-no-such-option", "1"])
    with pytest.raises(backend.RenderUnavailable, match="video encoding failed"):
        render.write_video(
            tmp_path / "bad.mp4", synthetic_frames(200, h=240, w=320), fps=10.0, fresh=fresh
        )
    assert list(tmp_path.iterdir()) == []
