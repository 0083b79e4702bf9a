"""quadmj view without a display: the time keeping, the path geoms and the replay loop
against a stand-in for mujoco.viewer's passive handle."""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np
import pytest

from quadmj.cli import main
from quadmj.errors import InputError
from quadmj.twin import TwinMap, load_model
from quadmj.viewer import KEY_SPACE, Playback, drone_points, path_geoms, view


def test_playback_maps_wall_time_to_samples_with_pause_speed_and_loop():
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)  # 301 samples, 3 s
    pb = Playback(t, start=100.0)
    assert pb.index(100.0) == 0 and pb.index(99.0) == 0  # before the start: the first
    assert pb.time(101.005) == pytest.approx(1.005)
    assert pb.index(101.005) == 100  # the last sample at or before 1.005 s
    pb.toggle(101.5)  # pause at 1.5 s ...
    assert pb.paused and pb.time(150.0) == pytest.approx(1.5)
    pb.toggle(160.0)  # ... resume 58.5 s later where it was
    assert pb.time(160.5) == pytest.approx(2.0)
    assert pb.index(1e6) == 300 and pb.finished(1e6)  # held at the end
    fast = Playback(t, speed=2.0, start=0.0)
    assert fast.time(1.0) == pytest.approx(2.0) and fast.index(1.0) == 200
    looped = Playback(t, loop=True, start=0.0)
    assert looped.time(4.0) == pytest.approx(1.0) and not looped.finished(4.0)
    with pytest.raises(InputError, match="increasing"):
        Playback([0.0, 0.0])
    with pytest.raises(InputError, match="speed"):
        Playback(t, speed=0)


def test_path_geoms_connect_the_points():
    model = load_model()
    scene = mujoco.MjvScene(model, maxgeom=10)
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 2.0]])
    assert path_geoms(scene, pts, (1, 0, 0, 1)) == 2  # the repeated point adds nothing
    g = scene.geoms[1]
    assert np.allclose(g.pos, [1, 0, 1]) and g.size[2] == pytest.approx(1.0)  # half length
    assert path_geoms(scene, np.zeros((30, 3)) + np.arange(30)[:, None], (0, 1, 0, 1)) == 8
    assert scene.ngeom == 10  # full: stops instead of overflowing


def test_drone_points_are_the_drone_body_positions():
    model = load_model()
    x = np.zeros((5, 8))
    x[:, 0] = np.linspace(0, 2, 5)
    x[:, 1] = np.linspace(0, 1, 5)
    pts = drone_points(model, x)
    tmap, data = TwinMap(model), mujoco.MjData(model)
    for k in range(5):
        tmap.set_state(data, x[k])
        mujoco.mj_forward(model, data)
        assert np.allclose(pts[k], data.xpos[tmap.drone_body])
    assert np.allclose(np.diff(pts[:, 0]), 0.5)  # xp moves the drone along world x


class _FakeViewer:
    """What ``view`` uses of mujoco.viewer's passive handle; presses space once, closes
    after a few frames, and records the states shown."""

    def __init__(self, model, data, key_callback, frames=6):
        self.model, self.data, self.key = model, data, key_callback
        self.user_scn = mujoco.MjvScene(model, maxgeom=1000)
        self.frames, self.shown, self.synced = frames, [], 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def lock(self):
        return contextlib.nullcontext()

    def is_running(self):
        return self.synced < self.frames

    def sync(self):
        self.shown.append(self.data.time)
        self.synced += 1
        if self.synced == 2:
            self.key(KEY_SPACE)  # pause: the shown time stops moving


def test_view_replays_a_saved_run(tmp_path):
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0] = t  # the drone flies along x at 1 m/s
    x_ref = x + 0.1
    np.savez(tmp_path / "run.npz", t=t, x=x, x_ref=x_ref, x_opt=x)
    made = {}

    def launch(model, data, key_callback):
        made["viewer"] = _FakeViewer(model, data, key_callback)
        return made["viewer"]

    view(tmp_path / "run.npz", launch=launch, speed=50.0, fps=100.0)
    v = made["viewer"]
    assert v.user_scn.ngeom > 50  # the desired and the optimal paths are drawn
    shown = np.array(v.shown)
    assert np.all(np.diff(shown[:2]) >= 0) and shown[1] > 0  # playing at 50x
    assert np.all(shown[2:] == shown[2])  # paused by the space key
    tmap = TwinMap(v.model)
    k = int(np.argmin(np.abs(t - v.data.time)))
    assert np.allclose(tmap.state(v.data), x[k], atol=1e-9)  # the state of the shown time


def test_view_without_display_is_one_line(tmp_path, monkeypatch, capsys):
    np.savez(tmp_path / "run.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(tmp_path / "run.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadmj view: the viewer needs a display") and err.count("\n") == 1
    assert main(["view", str(tmp_path / "missing.npz")]) == 2


def test_a_viewer_that_cannot_start_is_one_line(tmp_path, capsys, monkeypatch):
    import quadmj.viewer as qv

    np.savez(tmp_path / "run.npz", t=np.arange(3) * 0.1, x=np.zeros((3, 8)))

    def refuse(*args, **kwargs):
        raise RuntimeError("`launch_passive` requires that the Python script be run under\n"
                           "`mjpython` on macOS")  # fmt: skip

    with pytest.raises(qv.NoDisplay, match="the viewer could not start: .*mjpython"):
        view(tmp_path / "run.npz", launch=refuse)
