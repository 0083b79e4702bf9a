"""Flights to frames and to MP4 files: the public rendering functions.

``render_frames`` yields the frames of one flight, ``render_video`` encodes them to an MP4,
``render_side_by_side`` puts several flights next to each other (one panel each).
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from quadmj.errors import InputError
from quadmj.render.backend import require_gl
from quadmj.render.options import (
    VideoOptions,
    check_flight,
    check_inputs,
    check_labels,
    check_options,
    frame_times,
)
from quadmj.render.scene import Panel, resolve_model
from quadmj.render.video import check_output, write_video

if TYPE_CHECKING:
    import mujoco

__all__ = ["render_frames", "render_side_by_side", "render_video"]


def render_frames(
    x,
    *,
    t,
    model: mujoco.MjModel | None = None,
    x_ref=None,
    x_opt=None,
    u=None,
    rotor_max: float | None = None,
    labels: Mapping[str, Any] | None = None,
    options: VideoOptions = VideoOptions(),
) -> Iterator[np.ndarray]:
    """Frames [H, W, 3] uint8 of a flight, one per 1/fps of simulation time (``frame_times``).

    x: [N, 8] states at t: [N] [s]; model: the MjModel to film (default: the shipped twin);
    x_ref, x_opt: [N, 8] reference and optimal trajectories on the same t, drawn as paths of
    the drone (and, fainter, of the load) with a marker at the current point; u: [N-1, 2]
    the applied inputs (Fs, Fd) [N] and rotor_max the per-rotor thrust limit [N]: with both,
    a rotor at 0 or at the limit is drawn red; labels: e.g. {"controller": "LQR",
    "plant": "MuJoCo", "verdict": "tracked"}, shown with the time and the drone's position
    error |p - p_opt| (else |p - p_ref|); the verdict in green when "tracked", else red.
    Inputs are checked now; the renderer (one GL context) is made at the first frame and
    freed when the iterator ends or is closed. Raises InputError for bad input,
    RenderUnavailable when there is no OpenGL.
    """
    options = check_options(options)
    x, t, x_ref, x_opt = check_flight(x, t, x_ref, x_opt)
    u, rotor_max = check_inputs(u, rotor_max, len(t))
    labels = check_labels(labels)
    model = resolve_model(model, options.camera)
    require_gl()
    return _panel_frames([(model, x, t, x_ref, x_opt, labels, u, rotor_max)], options)


def _panel_frames(specs: Sequence[tuple], options: VideoOptions) -> Iterator[np.ndarray]:
    """Generator of frames of panels side by side (one panel: the plain frames)."""
    panels: list[Panel] = []
    try:
        for model, x, t, x_ref, x_opt, labels, u, rotor_max in specs:
            panels.append(Panel(model, x, t, x_ref, x_opt, labels, options, u, rotor_max))
        total = max(p.nframes for p in panels)
        for imgs in zip(*(p.frames(total) for p in panels)):
            yield imgs[0] if len(imgs) == 1 else np.concatenate(imgs, axis=1)
    finally:
        for p in panels:
            p.close()


def _count_frames(specs: Sequence[tuple], options: VideoOptions) -> int:
    return max(_frame_count(spec[2], options) for spec in specs)


def _frame_count(t, options: VideoOptions) -> int:
    return frame_times(t, options.fps, speed=options.speed, window=options.window).size


def _with_progress(frames: Iterator[np.ndarray], total: int, progress) -> Iterator[np.ndarray]:
    try:
        for k, frame in enumerate(frames, start=1):
            yield frame
            progress(k, total)
    finally:
        frames.close()  # type: ignore[attr-defined]


def render_video(
    path,
    x,
    *,
    t,
    model: mujoco.MjModel | None = None,
    x_ref=None,
    x_opt=None,
    u=None,
    rotor_max: float | None = None,
    labels: Mapping[str, Any] | None = None,
    options: VideoOptions = VideoOptions(),
    progress: Callable[[int, int], Any] | None = None,
) -> pathlib.Path:
    """Render a flight (see ``render_frames``) to an MP4 at path (see ``write_video``).

    progress: optional callable(k, total), called after frame k (1-based) went to the encoder.
    Returns the final path.
    """
    check_output(path)
    frames = render_frames(
        x,
        t=t,
        model=model,
        x_ref=x_ref,
        x_opt=x_opt,
        u=u,
        rotor_max=rotor_max,
        labels=labels,
        options=options,
    )
    if progress is not None:
        frames = _with_progress(frames, _frame_count(t, options), progress)
    return write_video(path, frames, fps=options.fps, options=options, fresh=True)


_RUN_KEYS = ("x", "t", "x_ref", "x_opt", "u", "rotor_max", "labels", "model")


def _run_spec(run, i: int, options: VideoOptions) -> tuple:
    if isinstance(run, Mapping):
        unknown = sorted(set(run) - set(_RUN_KEYS))
        if unknown:
            raise InputError(
                f"runs[{i}] has unknown keys {unknown}; expected some of {list(_RUN_KEYS)}"
            )
        get = run.get
    else:

        def get(key, default=None):
            return getattr(run, key, default)

    where = f"runs[{i}]"
    if get("x") is None or get("t") is None:
        raise InputError(f"{where} must give x [N, 8] and t [N] (as keys or attributes)")
    x, t, x_ref, x_opt = check_flight(get("x"), get("t"), get("x_ref"), get("x_opt"), where=where)
    u, rotor_max = check_inputs(get("u"), get("rotor_max"), len(t), where=where)
    model = resolve_model(get("model"), options.camera, where=where)
    return (model, x, t, x_ref, x_opt, check_labels(get("labels")), u, rotor_max)


def render_side_by_side(
    path,
    runs: Sequence[Any],
    *,
    options: VideoOptions = VideoOptions(),
    progress: Callable[[int, int], Any] | None = None,
) -> pathlib.Path:
    """Render flights next to each other (e.g. LQR | MPC) into one MP4 at path.

    runs: dicts or objects with x [N, 8], t [N] and optionally x_ref, x_opt, u, rotor_max,
    labels and model (an MjModel, e.g. a variant with a longer link; default: the shipped
    twin), as in ``render_frames``. Each panel is ``options.width`` x ``options.height``
    with its own renderer, so the video is len(runs) * width wide. Panel time runs from each
    flight's t[0]; the frame count is the longest flight's and shorter flights hold their
    last frame. Returns the final path.
    """
    options = check_options(options)
    if isinstance(runs, (str, bytes, Mapping)) or not isinstance(runs, Sequence) or not runs:
        raise InputError("runs must be a non-empty sequence of flights (dicts or objects)")
    specs = [_run_spec(run, i, options) for i, run in enumerate(runs)]
    check_output(path)
    require_gl()
    frames = _panel_frames(specs, options)
    if progress is not None:
        frames = _with_progress(frames, _count_frames(specs, options), progress)
    return write_video(path, frames, fps=options.fps, options=options, fresh=True)
