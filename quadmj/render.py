"""Headless video of a flight: MuJoCo frames of the twin, paths, an overlay, atomic H.264 MP4.

Notation (see ``quadmj.model``): x = [xp, yp, alpha, theta, vx, vy, w_alpha, w_theta] [8];
a flight is X: [N, 8] at sample times t: [N] (s, strictly increasing). The report's plane is
MuJoCo's x-z plane: the drone sits at world (xp, y0, yp) and the load at
(xp + L sin(alpha), y0, yp - L cos(alpha)), with y0 and L read from the model.

Frames are taken from *simulation time*, not physics steps: frame k shows time
t[0] + k / fps, the state linearly interpolated between samples, for
k = 0 .. floor(D fps) with D = t[-1] - t[0], so a flight gives ``floor(D fps) + 1`` frames
and both ends are shown when D fps is an integer (a 30 s flight at 30 fps: 901 frames).
``frame_times`` is that convention.

A frame is the view of ``VideoOptions.camera`` with the paths, then (``VideoOptions.inset``)
a close-up of the drone and load from the model's ``track`` camera in a bordered rectangle
at the bottom, then the overlay (text box and legend), all drawn in one GL pass.

OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported,
so ``select_gl_backend()`` must run before that. Importing this module calls it when
``mujoco`` is not imported yet (it only sets ``MUJOCO_GL`` when the user has not; with no
DISPLAY it picks ``egl``, else ``osmesa``); the CLI calls it first thing. This module imports
mujoco only inside functions. When no GL context can be made, rendering raises
``RenderUnavailable``.

Encoding: frames stream to an ``ffmpeg`` process through ``mediapy.VideoWriter`` (the
system ffmpeg, else the one shipped in the ``imageio-ffmpeg`` wheel), so rendering and
encoding run in parallel; the file appears under its final name only when complete.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import math
import os
import pathlib
import re
import secrets
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from quadmj.errors import InputError

if TYPE_CHECKING:
    import mujoco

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

NX = 8
_X264_PRESETS = (
    "ultrafast",
    "superfast",
    "veryfast",
    "faster",
    "fast",
    "medium",
    "slow",
    "slower",
    "veryslow",
)
_FPS_TOL = 1e-9  # relative slack of floor(D fps), so 2.0 s at 15 fps is 31 frames

# Okabe-Ito-like colours that stand out on the sky and the grey floor (RGBA, float32).
_RGBA_REF = np.array([0.80, 0.18, 0.52, 1.0], np.float32)  # reference: magenta
_RGBA_OPT = np.array([0.00, 0.62, 0.45, 1.0], np.float32)  # optimal: bluish green
_RGBA_FLOWN = np.array([0.10, 0.35, 0.75, 1.0], np.float32)  # flown trail: blue
_RGBA_LINK = np.array([0.25, 0.25, 0.28, 1.0], np.float32)
_LOAD_FADE = 0.45  # load paths: the drone path's colour mixed with white, and thinner
_BACKDROP_RGB = np.array([0.78, 0.86, 0.945])  # the shipped skybox's colour in the side view
_RGBA_BOX = (0.10, 0.12, 0.16, 0.62)  # overlay boxes
_RGB_TEXT, _RGB_KEY = (1.0, 1.0, 1.0), (0.72, 0.78, 0.86)
_RGBA_BORDER = (0.10, 0.12, 0.16, 1.0)  # the inset's frame: the overlay boxes' colour, opaque
_INSET_CAMERA = "track"
_ZERO3, _EYE9 = np.zeros(3), np.eye(3).ravel()


def _circle(n: int) -> np.ndarray:
    """A closed n-gon of radius 1 in the x-z plane, [n + 1, 3]."""
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([np.cos(a), np.zeros_like(a), np.sin(a)])


_CIRCLE = _circle(16)  # target rings in the frame (~11 px radius at 640 x 480)
# In the close-up (~21 px): within 0.7 px of a circle; every segment is a draw call.
_CIRCLE_INSET = _circle(12)


class RenderUnavailable(RuntimeError):
    """No OpenGL context can be created here, so no video can be rendered."""


def _lighter(rgba: np.ndarray, fade: float) -> np.ndarray:
    """rgba mixed with white by fade (opaque: transparency would need a sorted scene)."""
    out = rgba.copy()
    out[:3] = rgba[:3] + fade * (1.0 - rgba[:3])
    return out


# ----------------------------------------------------------------------------------------
# OpenGL backend
# ----------------------------------------------------------------------------------------

_backend_choice: tuple[str | None, str] | None = None  # (backend, why), cached
_gl_status: tuple[bool, str] | None = None


def _egl_context_works() -> tuple[bool, str]:
    """Create (and destroy) a headless EGL context through ctypes, without PyOpenGL.

    PyOpenGL and mujoco fix their platform at import, so the probe must not import them.
    """
    name = ctypes.util.find_library("EGL") or "libEGL.so.1"
    try:
        egl = ctypes.CDLL(name)
    except OSError as exc:
        return False, f"libEGL not found ({exc})"
    vp, i32, u32 = ctypes.c_void_p, ctypes.c_int32, ctypes.c_uint32
    pi32 = ctypes.POINTER(i32)
    egl.eglGetProcAddress.restype = vp
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]

    def ext(fname: str, restype, *argtypes):
        addr = egl.eglGetProcAddress(fname.encode())
        return ctypes.CFUNCTYPE(restype, *argtypes)(addr) if addr else None

    query_devices = ext("eglQueryDevicesEXT", u32, i32, ctypes.POINTER(vp), pi32)
    platform_display = ext("eglGetPlatformDisplayEXT", vp, u32, vp, pi32)
    if query_devices is None or platform_display is None:
        return False, "EGL has no device platform (EGL_EXT_device_enumeration)"
    for fname, restype, argtypes in (
        ("eglInitialize", u32, [vp, pi32, pi32]),
        ("eglChooseConfig", u32, [vp, pi32, ctypes.POINTER(vp), i32, pi32]),
        ("eglBindAPI", u32, [u32]),
        ("eglCreateContext", vp, [vp, vp, vp, pi32]),
        ("eglDestroyContext", u32, [vp, vp]),
        ("eglTerminate", u32, [vp]),
    ):
        getattr(egl, fname).restype = restype
        getattr(egl, fname).argtypes = argtypes
    devices = (vp * 16)()
    count = i32(0)
    if not query_devices(16, devices, ctypes.byref(count)) or count.value == 0:
        return False, "EGL found no devices"
    # EGL_SURFACE_TYPE: PBUFFER_BIT, EGL_RENDERABLE_TYPE: OPENGL_BIT, EGL_NONE
    attribs = (i32 * 5)(0x3033, 0x0001, 0x3040, 0x0008, 0x3038)
    for k in range(count.value):
        display = platform_display(0x313F, devices[k], None)  # EGL_PLATFORM_DEVICE_EXT
        if not display or not egl.eglInitialize(display, None, None):
            continue
        try:
            config, nconf = vp(), i32(0)
            ok = egl.eglChooseConfig(display, attribs, ctypes.byref(config), 1, ctypes.byref(nconf))
            if ok and nconf.value > 0 and egl.eglBindAPI(0x30A2):  # EGL_OPENGL_API
                context = egl.eglCreateContext(display, config, None, None)
                if context:
                    egl.eglDestroyContext(display, context)
                    return True, f"EGL device {k} of {count.value}"
        finally:
            egl.eglTerminate(display)
    return False, f"EGL could not create an OpenGL context on any of {count.value} devices"


def select_gl_backend() -> str | None:
    """Choose ``MUJOCO_GL`` before mujoco is imported; returns the backend, None if there is none.

    A value the user set is kept. Else, with a DISPLAY (or Wayland), MuJoCo's default ``glfw``
    is left alone; with none, ``egl`` when an EGL context can be created, else ``osmesa`` when
    libOSMesa exists (both set in ``os.environ``). Called after ``import mujoco``, it cannot
    change anything and reports what mujoco uses. The answer is cached.
    """
    global _backend_choice
    if _backend_choice is not None:
        return _backend_choice[0]
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if user:
        _backend_choice = (user, "MUJOCO_GL was set")
    elif "mujoco" in sys.modules:
        _backend_choice = ("glfw", "mujoco was imported before select_gl_backend(), with glfw")
    elif os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        _backend_choice = ("glfw", "a display exists")
    else:
        ok, why = _egl_context_works()
        if ok:
            os.environ["MUJOCO_GL"] = "egl"
            _backend_choice = ("egl", why)
        elif ctypes.util.find_library("OSMesa"):
            os.environ["MUJOCO_GL"] = "osmesa"
            _backend_choice = ("osmesa", f"no usable EGL ({why}); libOSMesa found")
        else:
            _backend_choice = (None, f"no DISPLAY, no usable EGL ({why}) and no libOSMesa")
    return _backend_choice[0]


def gl_available() -> tuple[bool, str]:
    """(ok, reason): whether a tiny offscreen OpenGL canvas can be made and render (cached)."""
    global _gl_status
    if _gl_status is None:
        _gl_status = _probe_gl()
    return _gl_status


def _probe_gl() -> tuple[bool, str]:
    backend = select_gl_backend()
    why = _backend_choice[1] if _backend_choice else ""
    if backend is None:
        return False, f"no OpenGL for rendering: {why}"
    try:
        import mujoco

        if backend == "osmesa":
            # A GLContext whose creation fails reports a second error from its __del__;
            # PyOpenGL's own check (imported by mujoco for osmesa) avoids creating one.
            from OpenGL import osmesa

            if not bool(osmesa.OSMesaCreateContextExt):
                raise RuntimeError("libOSMesa not found (install it, or use MUJOCO_GL=egl)")
        m = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><geom size='1'/></worldbody></mujoco>"
        )
        scene = mujoco.MjvScene(m, maxgeom=10)
        mujoco.mjv_updateScene(
            m,
            mujoco.MjData(m),
            mujoco.MjvOption(),
            None,
            mujoco.MjvCamera(),
            mujoco.mjtCatBit.mjCAT_ALL,
            scene,
        )
        canvas = _Canvas(m, 8, 8)
        try:
            canvas.render(scene)
            canvas.read()
        finally:
            canvas.close()
    except Exception as exc:  # any backend failure means: no video here
        cause = exc.__cause__ if isinstance(exc, RenderUnavailable) and exc.__cause__ else exc
        msg = " ".join(str(cause).split()) or type(cause).__name__
        hint = ""
        if _backend_choice and _backend_choice[1].startswith("mujoco was imported"):
            hint = "; set MUJOCO_GL=egl (or call select_gl_backend()) before importing mujoco"
        return False, f"MUJOCO_GL={backend} ({why}) cannot render: {msg}{hint}"
    return True, f"MUJOCO_GL={backend} ({why})"


def _require_gl() -> None:
    ok, reason = gl_available()
    if not ok:
        raise RenderUnavailable(f"video rendering is unavailable: {reason}")


if "mujoco" not in sys.modules:  # the earliest moment this module can choose the backend
    select_gl_backend()


# ----------------------------------------------------------------------------------------
# Options and input checks
# ----------------------------------------------------------------------------------------


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v: Any) -> bool:
    return _is_int(v) or isinstance(v, (float, np.floating))


@dataclasses.dataclass(frozen=True, kw_only=True)
class VideoOptions:
    """How a flight is filmed and encoded.

    Attributes:
      width, height: frame size [px], positive and even (H.264 yuv420p halves the chroma).
      fps: frames per second of simulation time [1/s].
      camera: name of a camera in the model (``"side"``: fixed, frames the report's flights;
        ``"track"``: follows the drone).
      shadows: shadow mapping. Off by default: on a 2-core CPU (Mesa llvmpipe) it adds ~9 ms
        per frame at 640x480, so a 30 s video takes ~16.5 s instead of ~7.5-9.5 s, over the
        10 s budget.
      reflection: the floor's mirror image (renders the scene twice; ~+5 ms per frame).
      skybox: draw the model's skybox. Off by default: a software rasterizer spends ~3 ms
        per frame (8 ms of CPU) on it; a flat backdrop of the sky's colour stands in.
      antialias: multisample count of the offscreen buffer (0 = none; 4 looks smoother but
        costs ~2.5x the render time on a software rasterizer).
      show_paths: draw the reference, optimal and flown paths, and the target markers.
      overlay: draw the text box (time, labels, tracking error) and the colour legend.
      inset: a picture-in-picture close-up of the drone and its load, filmed by the model's
        ``"track"`` camera (it keeps the drone at a fixed spot), bordered, at the bottom of
        the frame left of the legend, where the report's flights never go. Of the paths it
        shows only the target rings. ~1 ms per frame. Skipped, silently, when the model has
        no camera named ``"track"``, when ``camera`` is ``"track"`` itself (it would repeat
        the frame), and when the frame is too narrow to hold it beside the legend (at 0.3:
        below ~210 px wide).
      inset_scale: the inset's size as a fraction of the frame's, in (0, 0.5]: 0.3 gives
        192 x 144 px in a 640 x 480 frame.
      crf: H.264 constant rate factor, 0 (lossless) .. 51 (worst); ~18-23 is visually clean.
      preset: x264 speed preset (``ultrafast`` .. ``veryslow``).
    """

    width: int = 640
    height: int = 480
    fps: float = 30.0
    camera: str = "side"
    shadows: bool = False
    reflection: bool = False
    skybox: bool = False
    antialias: int = 0
    show_paths: bool = True
    overlay: bool = True
    inset: bool = True
    inset_scale: float = 0.3
    crf: float = 20.0
    preset: str = "veryfast"

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not _is_int(v) or v <= 0 or v % 2:
                raise InputError(
                    f"VideoOptions.{name} must be a positive even integer (H.264 with yuv420p "
                    f"needs even sizes), got {v!r}"
                )
        if not _is_real(self.fps) or not math.isfinite(self.fps) or self.fps <= 0:
            raise InputError(f"VideoOptions.fps must be a positive number, got {self.fps!r}")
        if not isinstance(self.camera, str) or not self.camera:
            raise InputError(f"VideoOptions.camera must be a camera name, got {self.camera!r}")
        for name in ("shadows", "reflection", "skybox", "show_paths", "overlay", "inset"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(
                    f"VideoOptions.{name} must be True or False, got {getattr(self, name)!r}"
                )
        if not _is_int(self.antialias) or not 0 <= self.antialias <= 16:
            raise InputError(
                f"VideoOptions.antialias must be an integer sample count in 0..16, "
                f"got {self.antialias!r}"
            )
        scale = self.inset_scale
        if not _is_real(scale) or not math.isfinite(scale) or not 0 < scale <= 0.5:
            raise InputError(
                f"VideoOptions.inset_scale must be a number in (0, 0.5] (the inset's size as a "
                f"fraction of the frame's), got {scale!r}"
            )
        if not _is_real(self.crf) or not 0 <= self.crf <= 51:
            raise InputError(f"VideoOptions.crf must be a number in 0..51, got {self.crf!r}")
        if self.preset not in _X264_PRESETS:
            raise InputError(
                f"VideoOptions.preset must be one of {', '.join(_X264_PRESETS)}, "
                f"got {self.preset!r}"
            )


def frame_times(t, fps: float) -> np.ndarray:
    """Times [s] of the video frames of samples at t [N]: t[0] + k / fps, k = 0 .. floor(D fps).

    D = t[-1] - t[0]; the count is floor(D fps) + 1 (a one-sample flight gives one frame).
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise InputError(f"t must be a non-empty array [N] of times [s], got shape {t.shape}")
    if not _is_real(fps) or not math.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps!r}")
    duration = float(t[-1] - t[0])
    count = math.floor(duration * fps * (1.0 + _FPS_TOL) + _FPS_TOL) + 1
    return np.minimum(t[0] + np.arange(count) / fps, t[-1])


def _check_flight(x, t, x_ref=None, x_opt=None, *, where: str = "") -> tuple:
    """Validated float arrays (x [N, 8], t [N], x_ref, x_opt [N, 8] or None)."""
    pre = f"{where}: " if where else ""

    def floats(name: str, value) -> np.ndarray:
        try:
            return np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InputError(
                f"{pre}{name} must be a numeric array, got {type(value).__name__}"
            ) from None

    x = floats("x", x)
    if x.ndim != 2 or x.shape[1] != NX or x.shape[0] == 0:
        raise InputError(
            f"{pre}x must be an array [N, 8] of states (xp, yp, alpha, theta, vx, vy, w_alpha, "
            f"w_theta), got shape {x.shape}"
        )
    n = x.shape[0]
    t = floats("t", t)
    if t.shape != (n,):
        raise InputError(f"{pre}t must be an array [N] = [{n}] of times [s], got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError(
            f"{pre}t must be finite, got a non-finite time at index "
            f"{int(np.flatnonzero(~np.isfinite(t))[0])}"
        )
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise InputError(
            f"{pre}t must be strictly increasing, got t[{i}] = {t[i]:g} and t[{i + 1}] = "
            f"{t[i + 1]:g}"
        )
    arrays = {"x": x}
    for name, arr in (("x_ref", x_ref), ("x_opt", x_opt)):
        if arr is not None:
            arr = floats(name, arr)
            if arr.shape != (n, NX):
                raise InputError(
                    f"{pre}{name} must be an array [N, 8] = [{n}, 8] like x, got shape {arr.shape}"
                )
        arrays[name] = arr
    for name, arr in arrays.items():
        bad = None if arr is None else ~np.all(np.isfinite(arr), axis=1)
        if bad is not None and np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"{pre}{name} must be finite, got a non-finite state at index {i} (t = {t[i]:g} s)"
            )
    return x, t, arrays["x_ref"], arrays["x_opt"]


def _check_labels(labels) -> dict[str, str]:
    if labels is None:
        return {}
    if not isinstance(labels, Mapping):
        raise InputError(
            f"labels must be a dict like {{'controller': 'LQR'}}, got {type(labels).__name__}"
        )
    return {str(k): str(v) for k, v in labels.items()}


def _interp(t: np.ndarray, x: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """States [K, 8] at times tq [K], linear between samples (t [N], x [N, 8])."""
    if x.shape[0] == 1:
        return np.repeat(x, tq.size, axis=0)
    return np.column_stack([np.interp(tq, t, x[:, j]) for j in range(x.shape[1])])


def _simplify(points: np.ndarray, tol: float, max_points: int) -> np.ndarray:
    """Indices of a polyline [P, 3] kept by Ramer-Douglas-Peucker with tolerance tol [m]."""
    n = points.shape[0]
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, bool)
    keep[[0, n - 1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        seg = b - a
        rel = points[i + 1 : j] - a
        den = float(seg @ seg)
        if den > 0:
            s = np.clip(rel @ seg / den, 0.0, 1.0)
            d = np.linalg.norm(rel - s[:, None] * seg, axis=1)
        else:
            d = np.linalg.norm(rel, axis=1)
        k = int(np.argmax(d))
        if d[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    idx = np.flatnonzero(keep)
    if idx.size > max_points:  # noisy data: thin out evenly, keeping both ends
        idx = idx[np.unique(np.linspace(0, idx.size - 1, max_points).round().astype(int))]
    return idx


# ----------------------------------------------------------------------------------------
# Drawing: an offscreen canvas, one panel per flight
# ----------------------------------------------------------------------------------------


def _font_scale(height: int) -> int:
    """MuJoCo font scale (mjtFontScale, percent) for a frame height [px]: lines of ~4 % of it.

    100 % (18 px lines) is MuJoCo's smallest, so small frames get relatively large text.
    """
    for limit, scale in ((720, 100), (1000, 150), (1300, 200)):
        if height < limit:
            return scale
    return 250


class _Canvas:
    """An offscreen OpenGL canvas of one size: a GL context and a MuJoCo render context.

    The MjrContext's offscreen buffer is made exactly width x height (``model.vis`` is
    changed only while it is created, then restored), so no full-HD buffer is cleared per
    frame and any size works whatever the MJCF's ``offwidth``.
    """

    def __init__(self, model, width: int, height: int, *, samples: int = 0) -> None:
        import mujoco

        self.mj = mujoco
        self.width, self.height = width, height
        self.gl = self.con = None
        vis = model.vis
        saved = (vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples)
        try:
            self.gl = mujoco.GLContext(width, height)
            self.gl.make_current()
            vis.global_.offwidth, vis.global_.offheight = width, height
            vis.quality.offsamples = samples
            self.con = mujoco.MjrContext(model, _font_scale(height))
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        except Exception as exc:  # a missing or broken GL stack surfaces here
            self.close()
            msg = " ".join(str(exc).split()) or type(exc).__name__
            raise RenderUnavailable(
                f"video rendering is unavailable: no {width}x{height} OpenGL canvas ({msg})"
            ) from exc
        finally:
            vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples = saved
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.buf = np.empty((height, width, 3), np.uint8)

    def render(self, scene) -> None:
        """Draw the scene (text and rectangles may follow, then ``read``)."""
        self.gl.make_current()
        self.mj.mjr_render(self.rect, scene, self.con)

    def read(self) -> np.ndarray:
        """The frame [H, W, 3] uint8, top row first (a new array)."""
        self.mj.mjr_readPixels(self.buf, None, self.rect, self.con)
        return self.buf[::-1].copy()

    def text_width(self, text: str) -> int:
        widths = self.con.charWidth
        return int(sum(widths[ord(c)] if ord(c) < len(widths) else widths[63] for c in text))

    def close(self) -> None:
        if self.gl is not None:
            with contextlib.suppress(Exception):
                self.gl.make_current()
                if self.con is not None:
                    self.con.free()
            with contextlib.suppress(Exception):
                self.gl.free()
        self.gl = self.con = None


@dataclasses.dataclass
class _Path:
    points: np.ndarray  # [P, 3] world
    rgba: np.ndarray  # [4] float32
    width: float  # px
    times: np.ndarray | None = None  # [P] for the flown trail, drawn up to the current time


class _Panel:
    """Renders one flight with one model; frames at times t[0] + k / fps, held at the end."""

    _PATH_TOL = 2.5e-3  # m, polyline simplification tolerance (~0.6 px at 640 px)
    _MAX_PATH_POINTS = 300
    # Offsets along world y [m] (the camera looks along +y) so that overlapping lines have a
    # fixed order (flown trail in front of optimal in front of reference); the link line and
    # the target rings are moved towards the camera along their rays (no parallax) so that
    # they lie in front of the drone's geoms.
    _Y_REF, _Y_OPT, _Y_FLOWN = 0.006, 0.003, -0.002
    _LINK_Y = 0.004
    _RING_Y = 0.03
    # In the close-up the rings go behind the load's plane instead (the drone occludes them
    # and stays readable: it is large there), and the link line just in front of it.
    _INSET_RING_Y = -0.03
    _INSET_LINK_Y = 0.002
    _BACKDROP_EMISSION = 20.0  # makes the backdrop's colour ~95 % emission, ~5 % lighting

    def __init__(self, model, x, t, x_ref, x_opt, labels, options: VideoOptions) -> None:
        import mujoco

        from quadmj.twin import TwinMap

        self.mj = mujoco
        self.model = model
        self.options = options
        self.cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, options.camera)
        self.twin = TwinMap(model)
        self.data = mujoco.MjData(model)
        self.x, self.t, self.x_ref, self.x_opt = x, t, x_ref, x_opt
        self.labels = labels
        self.times = frame_times(t, options.fps)
        self.xs = _interp(t, x, self.times)
        self.xs_ref = _interp(t, x_ref, self.times) if x_ref is not None else None
        self.xs_opt = _interp(t, x_opt, self.times) if x_opt is not None else None
        target = self.xs_opt if self.xs_opt is not None else self.xs_ref
        self.error = None if target is None else np.hypot(*(self.xs[:, :2] - target[:, :2]).T)
        self.error_name = "opt" if self.xs_opt is not None else "ref"

        # Geometry of the report's plane in this model, at qpos0.
        mujoco.mj_kinematics(model, self.data)
        anchor = self.data.xanchor[self.twin.joint_ids[2]]
        self.link = float(np.linalg.norm(self.data.xipos[self.twin.load_body] - anchor))
        self.y0 = float(self.data.xpos[self.twin.drone_body][1])
        self.anchor_offset = anchor - self.data.xpos[self.twin.drone_body]

        self.line_w = max(1.0, round(5.0 * options.width / 640.0) / 2)  # 2.5 px at 640
        self.paths = self._build_paths() if options.show_paths else []

        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = self.cam
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0  # the rotor sites are for actuators, not for show
        n_user = sum(p.points.shape[0] for p in self.paths) + 2 * _CIRCLE.shape[0] + 8
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + n_user + 100)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = options.skybox
        self._set_costly_flags(options.shadows, options.reflection)
        self.canvas = _Canvas(model, options.width, options.height, samples=options.antialias)
        try:
            self.backdrop_rgba = None if options.skybox else self._calibrate_backdrop()
            self.legend = self._legend_entries() if options.overlay else []
            self._setup_inset()
        except BaseException:
            self.canvas.close()
            raise

    # -- construction ---------------------------------------------------------------------
    def _set_costly_flags(self, shadows: bool, reflection: bool) -> None:
        """Shadows and reflections: each one more pass over the scene."""
        flags = self.scene.flags
        flags[self.mj.mjtRndFlag.mjRND_SHADOW] = shadows
        flags[self.mj.mjtRndFlag.mjRND_REFLECTION] = reflection

    def _setup_inset(self) -> None:
        """The close-up's camera and rectangles (``self.inset_cam`` = -1: no inset)."""
        mujoco, options = self.mj, self.options
        self.inset_cam = -1
        if not options.inset or options.camera == _INSET_CAMERA:
            return
        self.inset_cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, _INSET_CAMERA)
        if self.inset_cam < 0:  # a model without the camera: no inset (documented)
            return
        self.inset_camera = mujoco.MjvCamera()
        self.inset_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.inset_camera.fixedcamid = self.inset_cam
        W, H = options.width, options.height
        w = max(1, round(options.inset_scale * W))
        h = max(1, round(options.inset_scale * H))
        self.inset_border = max(1, round(W / 320))
        w, h = w + 2 * self.inset_border, h + 2 * self.inset_border
        pad = max(2, self.canvas.con.charHeight // 3)  # the overlay boxes' margin
        # Bottom, with the legend's margins, just left of the legend (the bottom left corner
        # is where the report's flights start, with the load hanging into it). A frame too
        # narrow for that (~200 px with the legend) has no free room: no inset.
        right = W - pad - (self._legend_width() + pad if self.legend else 0)
        if right - w < pad:
            self.inset_cam = -1
            return
        self.inset_rect = mujoco.MjrRect(right - w, pad, w, h)  # border included
        # The link rod: capsules and cylinders of the load body thinner than L / 20, drawn
        # as the link line instead (see _render_inset).
        model = self.model
        rods = (model.geom_bodyid == self.twin.load_body) & np.isin(
            model.geom_type, [mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER]
        )
        self.inset_rods = {
            int(i) for i in np.flatnonzero(rods & (model.geom_size[:, 0] < self.link / 20))
        }

    def _world(self, xs: np.ndarray, load: bool, dy: float = 0.0) -> np.ndarray:
        """World points [K, 3] of the drone (or the load) for states xs [K, 8], y + dy."""
        px, pz = xs[:, 0], xs[:, 1]
        if load:
            px = px + self.anchor_offset[0] + self.link * np.sin(xs[:, 2])
            pz = pz + self.anchor_offset[2] - self.link * np.cos(xs[:, 2])
        return np.column_stack([px, np.full_like(px, self.y0 + dy), pz])

    def _polyline(self, xs, load: bool, dy: float, rgba, width: float, times=None) -> _Path:
        pts = self._world(xs, load, dy)
        idx = _simplify(pts, self._PATH_TOL, self._MAX_PATH_POINTS)
        return _Path(
            np.ascontiguousarray(pts[idx]),
            np.asarray(rgba, np.float32),
            width,
            None if times is None else times[idx],
        )

    def _build_paths(self) -> list[_Path]:
        paths = []
        thin = max(1.0, self.line_w - 1.0)
        for xs, rgba, dy in (
            (self.x_ref, _RGBA_REF, self._Y_REF),
            (self.x_opt, _RGBA_OPT, self._Y_OPT),
        ):
            if xs is not None:
                paths.append(self._polyline(xs, True, dy, _lighter(rgba, _LOAD_FADE), thin))
                paths.append(self._polyline(xs, False, dy, rgba, self.line_w))
        flown = self._polyline(self.x, False, self._Y_FLOWN, _RGBA_FLOWN, thin, times=self.t)
        paths.append(flown)
        return paths

    def _legend_entries(self) -> list[tuple[str, np.ndarray]]:
        if not self.options.show_paths:
            return []
        entries = []
        if self.x_ref is not None:
            entries.append(("reference", _RGBA_REF))
        if self.x_opt is not None:
            entries.append(("optimal", _RGBA_OPT))
        entries.append(("flown", _RGBA_FLOWN))
        return entries

    def _calibrate_backdrop(self) -> np.ndarray:
        """rgba [4] that makes the backdrop render as _BACKDROP_RGB under this model's lights.

        Rendered colour = (emission + lighting) * rgba; one frame of the backdrop alone
        measures that gain.
        """
        mujoco = self.mj
        probe = 0.03
        mujoco.mj_forward(self.model, self.data)
        self._update_scene(self.camera, mujoco.mjtCatBit.mjCAT_ALL)
        self.scene.ngeom = 0
        self._add_backdrop(np.array([probe, probe, probe, 1.0], np.float32))
        self.canvas.render(self.scene)
        centre = self.canvas.read()[self.options.height // 2, self.options.width // 2]
        gain = centre.astype(float) / 255.0 / probe
        if not np.all((gain > 1.0) & (centre < 250)):  # unexpected lighting: assume none
            gain = np.full(3, self._BACKDROP_EMISSION)
        rgba = np.ones(4, np.float32)
        rgba[:3] = np.clip(_BACKDROP_RGB / gain, 0.0, 1.0)
        return rgba

    def _update_scene(self, camera, categories) -> None:
        """The model's geoms at ``self.data`` seen from ``camera`` into ``self.scene``."""
        self.mj.mjv_updateScene(
            self.model, self.data, self.option, None, camera, categories, self.scene
        )

    # -- per frame --------------------------------------------------------------------------
    @property
    def nframes(self) -> int:
        return self.times.size

    def frame(self, k: int) -> np.ndarray:
        """Frame [H, W, 3] uint8 number k (k past the end holds the last frame's state)."""
        mujoco = self.mj
        k = min(k, self.nframes - 1)
        self.twin.set_state(self.data, self.xs[k])
        mujoco.mj_forward(self.model, self.data)
        self._update_scene(self.camera, mujoco.mjtCatBit.mjCAT_ALL)
        if self.backdrop_rgba is not None:
            self._add_backdrop(self.backdrop_rgba)
        self._add_link(self.cam, self._LINK_Y)
        if self.options.show_paths:
            self._add_paths(k)
            self._add_rings(k, self.cam, self._RING_Y, _CIRCLE)
        self.canvas.render(self.scene)
        if self.inset_cam >= 0:
            self._render_inset(k)
        if self.options.overlay:
            rows = [("time", f"{self.times[k]:.2f} s")]
            rows += list(self.labels.items())
            if self.error is not None:
                rows.append((f"error vs {self.error_name}", f"{1e3 * self.error[k]:.1f} mm"))
            self._draw_box(rows, top=True)
            if self.legend:
                self._draw_box([(name, None) for name, _ in self.legend], top=False)
        return self.canvas.read()

    def _render_inset(self, k: int) -> None:
        """The close-up: the scene from the inset camera in its rectangle, framed by MuJoCo.

        Only the moving bodies are shown, not the world's static geoms: the floor, metres
        behind the drone, would read as ground right under the load. Of the paths only the
        target rings are drawn, behind the drone. On a software rasterizer the cost is in
        the vertices of the tessellated geoms, not in the few pixels, so the pass is kept
        lean: no shadows or reflections (each another pass over the scene), translucent
        geoms (the rotors) drawn opaque (MuJoCo draws translucent ones twice, sorted), and
        the link rod's capsule left to the link line, which is drawn anyway. About half the
        cost of the plain second pass: ~1 ms per frame at 640 x 480.
        """
        mujoco, cam, scene = self.mj, self.inset_cam, self.scene
        self._update_scene(
            self.inset_camera, mujoco.mjtCatBit.mjCAT_DYNAMIC | mujoco.mjtCatBit.mjCAT_DECOR
        )
        for i in range(scene.ngeom):  # the model's geoms: a handful
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self.inset_rods:
                g.type = mujoco.mjtGeom.mjGEOM_NONE  # drawn as nothing
            elif g.rgba[3] < 1.0:
                g.rgba[3] = 1.0
        if self.backdrop_rgba is not None:
            self._add_backdrop(self.backdrop_rgba, cam, self.inset_rect)
        self._add_link(cam, self._INSET_LINK_Y)
        if self.options.show_paths:
            self._add_rings(k, cam, self._INSET_RING_Y, _CIRCLE_INSET)
        self._set_costly_flags(False, False)
        scene.framewidth = self.inset_border
        scene.framergb[:] = _RGBA_BORDER[:3]
        mujoco.mjr_render(self.inset_rect, scene, self.canvas.con)
        scene.framewidth = 0
        self._set_costly_flags(self.options.shadows, self.options.reflection)

    def _add_geom(self, kind, rgba, size, pos, mat=None):
        """Append a user geom to the scene; None when the scene is full."""
        scene = self.scene
        if scene.ngeom >= scene.maxgeom:
            return None
        g = scene.geoms[scene.ngeom]
        self.mj.mjv_initGeom(g, kind, size, pos, _EYE9 if mat is None else mat, rgba)
        scene.ngeom += 1
        return g

    def _add_line(self, rgba, width: float, a, b) -> None:
        g = self._add_geom(self.mj.mjtGeom.mjGEOM_LINE, rgba, _ZERO3, _ZERO3)
        if g is not None:
            self.mj.mjv_connector(g, self.mj.mjtGeom.mjGEOM_LINE, width, a, b)

    def _add_backdrop(self, rgba, cam: int | None = None, rect=None) -> None:
        """A plate facing camera cam (default: the main one) just inside the far plane, in
        the sky's colour, filling a viewport rect (default: the frame).

        It stands in for the skybox, which costs more than the rest of the frame on a
        software rasterizer; it follows the camera, so it works with tracking cameras too.
        """
        model, data = self.model, self.data
        cam = self.cam if cam is None else cam
        rect = self.canvas.rect if rect is None else rect
        depth = 0.9 * model.vis.map.zfar * model.stat.extent
        xmat = data.cam_xmat[cam].reshape(3, 3)  # columns: the camera's axes (it looks along -z)
        if model.cam_projection[cam] == self.mj.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            half_h = 0.5 * model.cam_fovy[cam]
        else:
            half_h = depth * math.tan(math.radians(model.cam_fovy[cam]) / 2)
        half_w = half_h * rect.width / rect.height
        size = np.array([1.1 * half_w, 1.1 * half_h, 1e-3 * depth])
        pos = data.cam_xpos[cam] - depth * xmat[:, 2]
        g = self._add_geom(self.mj.mjtGeom.mjGEOM_BOX, rgba, size, pos, xmat.ravel())
        if g is not None:
            g.emission = self._BACKDROP_EMISSION
            g.specular = g.shininess = g.reflectance = 0.0
            g.castshadow = 0

    def _add_link(self, cam: int, dist: float) -> None:
        """Draw the link as a line dist [m] towards camera cam: its capsule (~1 px wide)
        breaks up without antialiasing."""
        data = self.data
        a, b = self._toward_camera(
            np.stack([data.xanchor[self.twin.joint_ids[2]], data.xipos[self.twin.load_body]]),
            dist,
            cam,
        )
        self._add_line(_RGBA_LINK, max(1.5, 0.6 * self.line_w), a, b)

    def _add_paths(self, k: int) -> None:
        for path in self.paths:
            pts = path.points
            if path.times is None:
                for i in range(pts.shape[0] - 1):
                    self._add_line(path.rgba, path.width, pts[i], pts[i + 1])
            else:  # the flown trail, up to the current time
                j = int(np.searchsorted(path.times, self.times[k], side="right"))
                for i in range(j - 1):
                    self._add_line(path.rgba, path.width, pts[i], pts[i + 1])
                if j >= 1:
                    now = self._world(self.xs[k : k + 1], False, self._Y_FLOWN)[0]
                    self._add_line(path.rgba, path.width, pts[j - 1], now)

    def _add_rings(self, k: int, cam: int, dist: float, circle: np.ndarray) -> None:
        """Target rings (polygons circle [P, 3] of radius 1) at frame k, moved dist [m]
        towards camera cam (in front of the drone in the main view, so they stay visible
        when it is on target)."""
        for xs, rgba, radius in ((self.xs_ref, _RGBA_REF, 0.045), (self.xs_opt, _RGBA_OPT, 0.03)):
            if xs is not None:
                centre = self._world(xs[k : k + 1], False)[0]
                ring = self._toward_camera(centre + radius * circle, dist, cam)
                for i in range(ring.shape[0] - 1):
                    self._add_line(rgba, self.line_w, ring[i], ring[i + 1])

    def _toward_camera(self, points: np.ndarray, dist: float, cam: int) -> np.ndarray:
        """Points [..., 3] moved dist [m] towards camera cam along their rays (same pixels)."""
        eye = self.data.cam_xpos[cam]
        ray = points - eye
        depth = np.linalg.norm(ray, axis=-1, keepdims=True)
        return eye + ray * (1.0 - dist / depth)

    def _draw_box(self, rows: list[tuple[str, str | None]], *, top: bool) -> None:
        """A translucent text box: top left (key, value rows) or bottom right (the legend)."""
        mujoco, canvas = self.mj, self.canvas
        W, H = canvas.width, canvas.height
        ch = canvas.con.charHeight
        pad, gap, lead = max(2, ch // 3), max(4, ch // 2), max(1, ch // 6)
        line_h = ch + lead
        if top:
            col1 = max(canvas.text_width(key) for key, _ in rows)
            col2 = max(canvas.text_width(value or "") for _, value in rows)
            w = 2 * pad + col1 + gap + col2
        else:  # legend: a swatch then the name
            col1 = 2 * ch
            w = self._legend_width()
        h = 2 * pad + len(rows) * line_h - lead
        box = mujoco.MjrRect(pad if top else W - w - pad, H - h - pad if top else pad, w, h)
        # mjr_rectangle sets the viewport to its rectangle and mjr_text places text relative
        # to the current viewport, so: the box, then all text (relative to it), then swatches.
        mujoco.mjr_rectangle(box, *_RGBA_BOX)
        swatches = []
        for i, (key, value) in enumerate(rows):
            y = box.bottom + h - pad - (i + 1) * line_h + lead  # bottom of row i [px]
            x1 = box.left + pad
            x2 = x1 + col1 + gap
            if top:
                self._text(box, key, x1, y, _RGB_KEY)
                self._text(box, value or "", x2, y, _RGB_TEXT)
            else:
                self._text(box, key, x2, y, _RGB_TEXT)
                thick = max(2, ch // 6)
                swatches.append((mujoco.MjrRect(x1, y + (ch - thick) // 2, col1, thick), key))
        colours = dict(self.legend)
        for rect, key in swatches:
            r, g, b = (float(c) for c in colours[key][:3])
            mujoco.mjr_rectangle(rect, r, g, b, 1.0)

    def _legend_width(self) -> int:
        """Width [px] of the legend box: padding, a swatch, a gap and the longest name."""
        ch = self.canvas.con.charHeight
        pad, gap = max(2, ch // 3), max(4, ch // 2)
        return 2 * pad + 2 * ch + gap + max(self.canvas.text_width(n) for n, _ in self.legend)

    def _text(self, box, text: str, x: int, y: int, rgb) -> None:
        """Text whose lower left corner is pixel (x, y) (origin bottom left), box the viewport."""
        self.mj.mjr_text(
            self.mj.mjtFont.mjFONT_NORMAL,
            text,
            self.canvas.con,
            (x - box.left) / box.width,
            (y - box.bottom) / box.height,
            *rgb,
        )

    def close(self) -> None:
        self.canvas.close()


# ----------------------------------------------------------------------------------------
# Frames
# ----------------------------------------------------------------------------------------


def _check_options(options) -> VideoOptions:
    if not isinstance(options, VideoOptions):
        raise InputError(f"options must be a VideoOptions, got {type(options).__name__}")
    return options


def render_frames(
    x,
    *,
    t,
    model: mujoco.MjModel | None = None,
    x_ref=None,
    x_opt=None,
    labels: Mapping[str, Any] | None = None,
    options: VideoOptions = VideoOptions(),
) -> Iterator[np.ndarray]:
    """Frames [H, W, 3] uint8 of a flight, one per 1/fps of simulation time (``frame_times``).

    x: [N, 8] states at t: [N] [s]; model: the MjModel to film (default: the shipped twin);
    x_ref, x_opt: [N, 8] reference and optimal trajectories on the same t, drawn as paths of
    the drone (and, fainter, of the load) with a marker at the current point; labels: e.g.
    {"controller": "LQR", "plant": "MuJoCo"}, shown with the time and the drone's position
    error |p - p_opt| (else |p - p_ref|). Inputs are checked now; the renderer (one GL
    context) is made at the first frame and freed when the iterator ends or is closed.
    Raises InputError for bad input, RenderUnavailable when there is no OpenGL.
    """
    options = _check_options(options)
    x, t, x_ref, x_opt = _check_flight(x, t, x_ref, x_opt)
    labels = _check_labels(labels)
    model = _resolve_model(model, options.camera)
    _require_gl()
    return _panel_frames([(model, x, t, x_ref, x_opt, labels)], options)


def _resolve_model(model, camera: str, where: str = "") -> mujoco.MjModel:
    """The model to film (default: the shipped twin), checked to have the camera."""
    import mujoco

    from quadmj.twin import TwinMap, load_model

    pre = f"{where}: " if where else ""
    if model is None:
        model = load_model()
    elif not isinstance(model, mujoco.MjModel):
        raise InputError(f"{pre}model must be a mujoco.MjModel or None, got {type(model).__name__}")
    TwinMap(model)  # the joints and actuators quadmj needs, named in the error if missing
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or f"#{i}"
            for i in range(model.ncam)
        ]
        raise InputError(
            f"{pre}VideoOptions.camera: the model has no camera named {camera!r} "
            f"(it has: {', '.join(names) or 'none'})"
        )
    return model


def _panel_frames(specs: Sequence[tuple], options: VideoOptions) -> Iterator[np.ndarray]:
    """Generator of frames of panels side by side (one panel: the plain frames)."""
    panels: list[_Panel] = []
    try:
        for spec in specs:
            panels.append(_Panel(*spec, options))
        total = max(p.nframes for p in panels)
        for k in range(total):
            imgs = [p.frame(k) for p in panels]
            yield imgs[0] if len(imgs) == 1 else np.concatenate(imgs, axis=1)
    finally:
        for p in panels:
            p.close()


def _count_frames(specs: Sequence[tuple], fps: float) -> int:
    return max(frame_times(spec[2], fps).size for spec in specs)


# ----------------------------------------------------------------------------------------
# Encoding
# ----------------------------------------------------------------------------------------


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary: the system's, else the one shipped by imageio-ffmpeg."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as exc:
        raise RenderUnavailable(
            f"video encoding is unavailable: no ffmpeg on PATH and imageio-ffmpeg has none ({exc})"
        ) from exc


def _check_output(path) -> pathlib.Path:
    try:
        path = pathlib.Path(path)
    except TypeError:
        raise InputError(f"path must be a file path, got {type(path).__name__}") from None
    if path.suffix.lower() != ".mp4":
        raise InputError(f"the video path must end in .mp4 (H.264 in MP4), got {str(path)!r}")
    if path.is_dir():
        raise InputError(f"the video path {str(path)!r} is a directory; expected a .mp4 file")
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise InputError(f"the output directory {str(parent)!r} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"the output directory {str(parent)!r} is not writable")
    return path


def _encoder_args(options: VideoOptions, width: int, height: int) -> list[str]:
    """ffmpeg output options: x264 preset and threads, MP4 (named: the temporary file has no
    .mp4 suffix) with its index first so players can start before the end is loaded.

    Up to 720p one x264 thread keeps up (~3 ms per 640x480 frame) and leaves the other
    cores to the software rasterizer, which is the bottleneck; larger frames use x264's
    default thread count.
    """
    threads = ["-threads", "1"] if width * height <= 1280 * 720 else []
    return ["-preset", options.preset, *threads, "-movflags", "+faststart", "-f", "mp4"]


def _widen_pipe(writer, frame_bytes: int) -> None:
    """Let the pipe to ffmpeg hold a whole frame (Linux), so a write rarely waits for it.

    The default 64 KiB pipe makes every frame a dozen round trips between the processes.
    Best effort: it uses mediapy's process handle, and silently does nothing without it.
    """
    proc = getattr(writer, "_proc", None)
    stdin = getattr(proc, "stdin", None)
    setpipe = 1031  # F_SETPIPE_SZ
    if stdin is None or not sys.platform.startswith("linux"):
        return
    import fcntl

    for size in (2 * frame_bytes, frame_bytes, 1 << 20):
        with contextlib.suppress(OSError, ValueError):
            fcntl.fcntl(stdin.fileno(), setpipe, size)
            return


def _abort(writer) -> None:
    """Stop the encoder at once and release it (a partial file may remain for the caller)."""
    proc = getattr(writer, "_proc", None)  # mediapy's ffmpeg process; absent: close() drains
    if proc is not None:
        with contextlib.suppress(OSError):
            proc.kill()
    with contextlib.suppress(Exception):
        writer.close()


def write_video(
    path,
    frames: Iterable[np.ndarray],
    *,
    fps: float | None = None,
    options: VideoOptions = VideoOptions(),
) -> pathlib.Path:
    """Encode frames [H, W, 3] uint8 to an H.264 (yuv420p) MP4 at path, atomically.

    fps: frames per second (default ``options.fps``); crf and preset from options. Frames
    stream to ffmpeg (its own process, so it encodes while the next frames render) into a
    hidden temporary file beside path, renamed to path only once complete: on any error or
    KeyboardInterrupt the temporary file is deleted and the exception re-raised. Returns
    the final path.
    """
    import mediapy

    options = _check_options(options)
    fps = options.fps if fps is None else fps
    if not _is_real(fps) or not math.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps!r}")
    final = _check_output(path)
    if not shutil.which("ffmpeg"):
        mediapy.set_ffmpeg(ffmpeg_exe())
    tmp = final.with_name(f".{final.name}.partial-{secrets.token_hex(4)}")
    iterator = iter(frames)
    writer = None
    try:
        first = next(iterator, None)
        if first is None:
            raise InputError("write_video got no frames; expected at least one [H, W, 3] image")
        first = np.asarray(first)
        if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
            raise InputError(
                f"frames must be uint8 arrays [H, W, 3], got {first.dtype} {first.shape}"
            )
        h, w = first.shape[:2]
        if h % 2 or w % 2:
            raise InputError(f"frames must have even sizes for yuv420p, got {w}x{h}")
        writer = mediapy.VideoWriter(
            tmp,
            (h, w),
            codec="h264",
            fps=float(fps),
            crf=float(options.crf),
            encoded_format="yuv420p",
            ffmpeg_args=_encoder_args(options, w, h),
        )
        writer.__enter__()
        _widen_pipe(writer, first.nbytes)
        writer.add_image(first)
        for frame in iterator:
            writer.add_image(frame)
        writer.close()  # waits for the encoder; raises if ffmpeg failed
        os.replace(tmp, final)
    except BaseException:
        if writer is not None:
            _abort(writer)
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        close = getattr(iterator, "close", None)
        if close is not None:  # release the renderer of a generator we were given
            with contextlib.suppress(Exception):
                close()
        raise
    return final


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
    labels: Mapping[str, Any] | None = None,
    options: VideoOptions = VideoOptions(),
    progress: Callable[[int, int], Any] | None = None,
) -> pathlib.Path:
    """Render a flight (see ``render_frames``) to an MP4 at path (see ``write_video``).

    progress: optional callable(k, total), called after frame k (1-based) went to the encoder.
    Returns the final path.
    """
    _check_output(path)
    frames = render_frames(
        x, t=t, model=model, x_ref=x_ref, x_opt=x_opt, labels=labels, options=options
    )
    if progress is not None:
        frames = _with_progress(frames, frame_times(t, options.fps).size, progress)
    return write_video(path, frames, fps=options.fps, options=options)


_RUN_KEYS = ("x", "t", "x_ref", "x_opt", "labels", "model")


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

    if get("x") is None or get("t") is None:
        raise InputError(f"runs[{i}] must give x [N, 8] and t [N] (as keys or attributes)")
    x, t, x_ref, x_opt = _check_flight(
        get("x"), get("t"), get("x_ref"), get("x_opt"), where=f"runs[{i}]"
    )
    model = _resolve_model(get("model"), options.camera, where=f"runs[{i}]")
    return (model, x, t, x_ref, x_opt, _check_labels(get("labels")))


def render_side_by_side(
    path,
    runs: Sequence[Any],
    *,
    options: VideoOptions = VideoOptions(),
    progress: Callable[[int, int], Any] | None = None,
) -> pathlib.Path:
    """Render flights next to each other (e.g. LQR | MPC) into one MP4 at path.

    runs: dicts or objects with x [N, 8], t [N] and optionally x_ref, x_opt, labels and
    model (an MjModel, e.g. a variant with a longer link; default: the shipped twin). Each
    panel is ``options.width`` x ``options.height`` with its own renderer, so the video is
    len(runs) * width wide. Panel time runs from each flight's t[0]; the frame count is the
    longest flight's and shorter flights hold their last frame. Returns the final path.
    """
    options = _check_options(options)
    if isinstance(runs, (str, bytes, Mapping)) or not isinstance(runs, Sequence) or not runs:
        raise InputError("runs must be a non-empty sequence of flights (dicts or objects)")
    specs = [_run_spec(run, i, options) for i, run in enumerate(runs)]
    _check_output(path)
    _require_gl()
    frames = _panel_frames(specs, options)
    if progress is not None:
        frames = _with_progress(frames, _count_frames(specs, options.fps), progress)
    return write_video(path, frames, fps=options.fps, options=options)


# ----------------------------------------------------------------------------------------
# Reading back
# ----------------------------------------------------------------------------------------

_STREAM_RE = re.compile(r"Stream #\S+.*?Video: (\w+).*?, (\w+)(?:\(.*?\))?, (\d+)x(\d+)")
_FPS_RE = re.compile(r"([\d.]+)(k?) fps")


def probe_video(path) -> dict[str, Any]:
    """Facts of a video file, read by decoding it with ffmpeg (no frames kept in memory).

    Returns {"width": int, "height": int, "fps": float, "frames": int, "codec": str,
    "pix_fmt": str}; frames counts the decoded frames.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"no video file at {str(path)!r}")
    exe = ffmpeg_exe()
    info = subprocess.run(
        [exe, "-hide_banner", "-i", str(path)], capture_output=True, text=True, check=False
    ).stderr
    stream = _STREAM_RE.search(info)
    fps = _FPS_RE.search(info)
    if stream is None or fps is None:
        tail = " ".join(info.split()[-20:])
        raise InputError(f"{str(path)!r} has no readable video stream (ffmpeg: {tail})")
    codec, pix_fmt, width, height = stream.group(1), stream.group(2), *map(int, stream.groups()[2:])
    nbytes = 0
    with subprocess.Popen(
        [
            exe,
            "-v",
            "error",
            "-i",
            str(path),
            "-map",
            "0:v:0",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    ) as proc:
        assert proc.stdout is not None
        while chunk := proc.stdout.read(1 << 20):
            nbytes += len(chunk)
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.returncode:
        raise InputError(f"could not decode {str(path)!r}: {err.strip()}")
    return {
        "width": width,
        "height": height,
        "fps": float(fps.group(1)) * (1000 if fps.group(2) else 1),
        "frames": nbytes // (width * height * 3),
        "codec": codec,
        "pix_fmt": pix_fmt,
    }
