"""``quadmj.show``: a run as an inline video in Jupyter, from any import order.

MuJoCo fixes its OpenGL backend when ``mujoco`` is first imported. ``show`` renders in
this process when it can (``import quadmj.render`` before ``mujoco`` picks ``egl`` on a
headless machine); when it cannot, typically because a notebook imported ``mujoco`` first
with the default ``glfw`` and there is no display, it renders in a fresh Python process,
where quadmj picks the backend before MuJoCo loads. The video shows the flown path with the
desired (reference) and the optimal paths, encoded by the system's ffmpeg or the one of
``imageio-ffmpeg``. It is returned as ``IPython.display.Video`` (embedded MP4) when IPython
is installed, else as an ``InlineVideo`` that Jupyter displays through ``_repr_html_``.
"""

from __future__ import annotations

import base64
import hashlib
import os
import pathlib
import subprocess
import sys
import tempfile
import warnings
from typing import Any

__all__ = ["InlineVideo", "show"]


class InlineVideo:
    """An MP4 file that notebooks display inline (embedded, base64). ``path``: the file."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = pathlib.Path(path)

    def _repr_html_(self) -> str:
        data = base64.b64encode(self.path.read_bytes()).decode("ascii")
        return (
            '<video controls loop autoplay muted playsinline style="max-width: 100%">'
            f'<source src="data:video/mp4;base64,{data}" type="video/mp4"></video>'
        )

    def __repr__(self) -> str:
        return f"InlineVideo({str(self.path)!r})"


def _as_npz(run) -> pathlib.Path:
    """A saved run's npz: the file or folder given, or the arrays of a run object saved to
    a temporary file."""
    from quadmj.errors import InputError

    if isinstance(run, (str, os.PathLike)):
        p = pathlib.Path(run)
        if p.is_dir():
            for name in ("closed_loop.npz", "trajectory.npz"):
                if (p / name).is_file():
                    return p / name
            raise InputError(f"{p} holds no closed_loop.npz or trajectory.npz")
        return p
    from quadmj.io import save_npz
    from quadmj.runs import OptimizeRun, TrackRun, closed_loop_arrays, trajectory_arrays

    if isinstance(run, TrackRun):
        arrays = closed_loop_arrays(run)
    elif isinstance(run, OptimizeRun):
        arrays = trajectory_arrays(run.problem, run.result)
    else:
        raise InputError(
            "show expects a TrackRun, an OptimizeRun, or the path of a closed_loop.npz, "
            f"trajectory.npz or run folder, got {type(run).__name__}"
        )
    folder = pathlib.Path(tempfile.mkdtemp(prefix="quadmj-show-"))
    return save_npz(folder / "run.npz", arrays)


def _video_path(npz: pathlib.Path, options) -> pathlib.Path:
    key = hashlib.sha256(f"{npz.resolve()}{npz.stat().st_mtime_ns}{options}".encode())
    folder = pathlib.Path(tempfile.gettempdir()) / "quadmj-show"
    folder.mkdir(exist_ok=True)
    return folder / f"{key.hexdigest()[:16]}.mp4"


def _cli_video_args(options) -> list[str]:
    args = ["--size", f"{options.width}x{options.height}", "--fps", f"{options.fps:g}"]
    args += ["--camera", options.camera]
    if options.shadows:
        args.append("--shadows")
    if not options.inset:
        args.append("--no-inset")
    return args


def _render_in_subprocess(npz: pathlib.Path, video: pathlib.Path, options, why: str):
    from quadmj.render import RenderUnavailable

    cmd = [sys.executable, "-m", "quadmj.cli", "render", str(npz), "--video", str(video)]
    proc = subprocess.run(
        [*cmd, "--quiet", *_cli_video_args(options)], capture_output=True, text=True
    )
    if proc.returncode != 0 or not video.is_file():
        detail = " ".join(proc.stderr.split()) or f"exit code {proc.returncode}"
        raise RenderUnavailable(
            f"cannot render here ({why}) nor in a fresh process ({detail}); set "
            "os.environ['MUJOCO_GL'] = 'egl' (or 'osmesa') before the first import of mujoco"
        )
    return video


def _gl_here(render) -> tuple[bool, str]:
    """Whether this process can render; without probing (GLFW warns when it fails) when
    mujoco was imported with glfw and there is no display."""
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if render.select_gl_backend() == "glfw" and headless and sys.platform.startswith("linux"):
        return False, "mujoco was imported with glfw and there is no display"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return render.gl_available()


def show(
    run: Any,
    *,
    video: str | os.PathLike | None = None,
    options=None,
    model_path: str | os.PathLike | None = None,
):
    """An inline video of ``run``: a ``TrackRun`` or ``OptimizeRun``, or the path of a
    ``closed_loop.npz``, ``trajectory.npz`` or run folder.

    video: where to write the MP4 (default: a cache file in the temporary folder, reused
    while the run's file is unchanged).
    options: ``quadmj.render.VideoOptions`` (default 640x480 at 30 fps). model_path: film
    with this MJCF instead of the run's own. Returns ``IPython.display.Video`` (embedded)
    when IPython is installed, else an ``InlineVideo``. Raises ``RenderUnavailable`` (one
    line, saying what to set) when no OpenGL can be had.
    """
    from quadmj import render  # before mujoco, when it can: picks the GL backend
    from quadmj.runs import read_run, render_files

    options = options or render.VideoOptions()
    npz = _as_npz(run)
    read_run(npz, model_path=model_path)  # a bad file: InputError here, not in a subprocess
    path = pathlib.Path(video) if video is not None else _video_path(npz, options)
    fresh = video is None and path.is_file() and path.stat().st_mtime_ns > npz.stat().st_mtime_ns
    ok, why = (True, "") if fresh else _gl_here(render)
    if fresh:
        pass  # the cached video of this same file and options
    elif ok:
        render_files([npz], path, options=options, model_path=model_path)
    elif model_path is None:
        _render_in_subprocess(npz, path, options, why)
    else:
        raise render.RenderUnavailable(f"video rendering is unavailable: {why}")
    try:
        from IPython.display import Video
    except ImportError:
        return InlineVideo(path)
    return Video(str(path), embed=True, html_attributes="controls loop autoplay muted")
