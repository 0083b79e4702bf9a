"""Headless video of a flight: MuJoCo frames of the twin, paths, an overlay, atomic H.264 MP4.

One module per concern:

  backend   which OpenGL backend MuJoCo uses (``select_gl_backend``), the offscreen canvas
  options   ``VideoOptions``, ``frame_times`` and the checks of what is filmed
  camera    the follow view (the default main camera), MuJoCo's camera of a picture
  scene     one panel: the MuJoCo scene of a flight per frame, its paths and markers
  overview  the follow view's inset: the whole flight, rendered once, the trail per frame
  overlay   the text box, the legend, the verdict, where the inset goes
  video     MP4 encoding through an ffmpeg process (atomic), ``probe_video``
  frames    ``render_frames``, ``render_video``, ``render_side_by_side``

OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported.
Importing this package calls ``select_gl_backend()`` when ``mujoco`` is not imported yet
(it only sets ``MUJOCO_GL`` when the user has not; with no DISPLAY it picks ``egl``, else
``osmesa``); the CLI calls it first thing. When no GL context can be made, rendering raises
``RenderUnavailable``.
"""

from __future__ import annotations

import sys

from quadmj.render.backend import RenderUnavailable, gl_available, select_gl_backend

if "mujoco" not in sys.modules:  # the earliest moment this package can choose the backend
    select_gl_backend()

from quadmj.render.frames import render_frames, render_side_by_side, render_video
from quadmj.render.options import VideoOptions, frame_times
from quadmj.render.video import ffmpeg_exe, probe_video, write_video

__all__ = [
    "RenderUnavailable",
    "VideoOptions",
    "ffmpeg_exe",
    "frame_times",
    "gl_available",
    "probe_video",
    "render_frames",
    "render_side_by_side",
    "render_video",
    "select_gl_backend",
    "write_video",
]
