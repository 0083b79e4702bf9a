"""Replay a saved run in MuJoCo's interactive viewer (``mujoco.viewer.launch_passive``).

The run's states x [N+1, 8] at times t [N+1] s are shown at wall-clock speed (times
``speed``), in the model the run was simulated in (``quadmj.runs.read_run``), with the
desired and the optimal drone paths drawn into the viewer's user scene. Space pauses
and resumes; the replay holds its last state (or starts again with ``loop=True``) until
the window is closed. Where there is no display, ``view`` raises ``NoDisplay``.

``Playback`` is the time keeping alone (wall clock -> run time -> sample index), so that
it is testable without a display.
"""

from __future__ import annotations

import itertools
import os
import sys
import time
from collections.abc import Callable

import numpy as np

from quadmj.errors import InputError

__all__ = ["NoDisplay", "Playback", "display_available", "path_geoms", "view"]

#: GLFW's key code of the space bar (the viewer's ``key_callback`` receives it).
KEY_SPACE = 32


class NoDisplay(RuntimeError):
    """No display to open a window on (the CLI's one-line message, exit code 2)."""


class Playback:
    """Run time of a replay as a function of the wall clock ``now`` [s], pausable.

    t: sample times [N+1] s (increasing). speed: run seconds per wall second. loop: start
    again after the end (else hold the last sample). ``start`` is the wall time of t[0].
    """

    def __init__(self, t, *, speed: float = 1.0, loop: bool = False, start: float = 0.0):
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
            raise InputError(f"t must be finite sample times [N], got shape {t.shape}")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise InputError("t must be increasing")
        if not (np.isfinite(speed) and speed > 0):
            raise InputError(f"speed must be a positive number, got {speed!r}")
        self.t, self.speed, self.loop = t, float(speed), loop
        self._origin = start  # wall time at which the replay would be at t[0]
        self._paused_at: float | None = None

    @property
    def duration(self) -> float:
        """Run time from the first to the last sample [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def paused(self) -> bool:
        return self._paused_at is not None

    def restart(self, now: float) -> None:
        """Show t[0] at wall time ``now`` (and play)."""
        self._origin, self._paused_at = now, None

    def toggle(self, now: float) -> None:
        """Pause, or resume where the replay was paused."""
        if self._paused_at is None:
            self._paused_at = now
        else:
            self._origin += now - self._paused_at
            self._paused_at = None

    def time(self, now: float) -> float:
        """The run time [s] shown at wall time ``now``."""
        wall = (self._paused_at if self._paused_at is not None else now) - self._origin
        elapsed = max(0.0, wall) * self.speed
        if self.loop and self.duration > 0:
            elapsed %= self.duration
        return float(self.t[0] + min(elapsed, self.duration))

    def index(self, now: float) -> int:
        """The last sample at or before ``time(now)``."""
        k = int(np.searchsorted(self.t, self.time(now) + 1e-12, side="right")) - 1
        return min(max(k, 0), self.t.size - 1)

    def finished(self, now: float) -> bool:
        return not self.loop and self.time(now) >= self.t[-1]


def display_available() -> tuple[bool, str]:
    """(ok, reason): whether a window can be opened here (a DISPLAY or Wayland on Linux)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            return False, "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    gl = os.environ.get("MUJOCO_GL", "").lower()
    if gl in ("egl", "osmesa"):
        return False, f"MUJOCO_GL={gl} is headless; unset it (the viewer needs glfw)"
    return True, "a display exists"


def path_geoms(scene, points: np.ndarray, rgba, *, radius: float = 0.004) -> int:
    """Add the polyline through ``points`` [P, 3] (world, m) to an ``MjvScene`` as thin
    capsules (as many as fit); returns the number added."""
    import mujoco

    points = np.asarray(points, dtype=float)
    rgba = np.asarray(rgba, dtype=np.float32)
    added = 0
    for a, b in itertools.pairwise(points):
        if scene.ngeom >= scene.maxgeom:
            break
        if np.linalg.norm(b - a) < 1e-9:
            continue
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), rgba)  # fmt: skip
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, a, b)
        scene.ngeom += 1
        added += 1
    return added


def drone_points(model, x: np.ndarray, *, max_points: int = 200) -> np.ndarray:
    """World positions [P, 3] of the drone's body for states x [N, 8] (every k-th state)."""
    import mujoco

    from quadmj.twin import TwinMap

    x = np.asarray(x, dtype=float)
    step = max(1, int(np.ceil(len(x) / max_points)))
    rows = list(range(0, len(x), step))
    if rows[-1] != len(x) - 1:
        rows.append(len(x) - 1)
    tmap, data = TwinMap(model), mujoco.MjData(model)
    out = np.empty((len(rows), 3))
    for i, k in enumerate(rows):
        tmap.set_state(data, x[k])
        mujoco.mj_kinematics(model, data)
        out[i] = data.xpos[tmap.drone_body]
    return out


def view(
    path,
    *,
    speed: float = 1.0,
    loop: bool = False,
    model_path=None,
    launch: Callable | None = None,
    fps: float = 60.0,
) -> None:
    """Replay the run saved at ``path`` in MuJoCo's passive viewer until its window is
    closed. ``launch``: the viewer factory (default ``mujoco.viewer.launch_passive``).
    Raises ``NoDisplay`` without a display, ``InputError`` for a bad file."""
    from quadmj.runs import read_run

    run = read_run(path, model_path=model_path)
    playback = Playback(run["t"], speed=speed, loop=loop)  # validates before any window
    if launch is None:
        ok, reason = display_available()
        if not ok:
            raise NoDisplay(f"the viewer needs a display: {reason}; use quadmj render instead")
        import mujoco.viewer

        launch = mujoco.viewer.launch_passive
    import mujoco

    from quadmj.twin import TwinMap

    model, x, t = run["model"], np.asarray(run["x"]), np.asarray(run["t"])
    tmap, data = TwinMap(model), mujoco.MjData(model)
    paths = [
        (drone_points(model, run[key]), rgba)
        for key, rgba in (("x_ref", (0.2, 0.4, 1.0, 0.8)), ("x_opt", (0.1, 0.7, 0.2, 0.8)))
        if run.get(key) is not None
    ]

    def on_key(keycode: int) -> None:
        if keycode == KEY_SPACE:
            playback.toggle(time.monotonic())

    try:
        handle = launch(model, data, key_callback=on_key)
    except RuntimeError as exc:  # e.g. macOS without mjpython, or GLFW without a screen
        raise NoDisplay(f"the viewer could not start: {' '.join(str(exc).split())}") from None
    with handle as viewer:
        with viewer.lock():
            viewer.user_scn.ngeom = 0
            for points, rgba in paths:
                path_geoms(viewer.user_scn, points, rgba)
        playback.restart(time.monotonic())
        while viewer.is_running():
            k = playback.index(time.monotonic())
            with viewer.lock():
                tmap.set_state(data, x[k])
                data.time = t[k]
                mujoco.mj_forward(model, data)
            viewer.sync()
            time.sleep(1.0 / fps)
