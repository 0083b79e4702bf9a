"""Which OpenGL backend MuJoCo renders with, and an offscreen canvas to render into.

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so
``select_gl_backend()`` must run before that; ``import quadmj.render`` calls it when
``mujoco`` is not imported yet, and the CLI first thing. A value the user set is kept; with
no display it picks ``egl`` when an EGL context can be made, else ``osmesa``.

The EGL check creates (and destroys) a context through ctypes, in-process, in ~0.05 s. A
probe reusing MuJoCo's own context code (a subprocess creating ``mujoco.GLContext`` with
``MUJOCO_GL=egl``) measured ~1.0 s here (Python start-up and ``import mujoco``), on every
command that renders, and it cannot run in this process (MuJoCo and PyOpenGL fix their
platform at import, so a failed in-process EGL attempt could not fall back to osmesa).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys

import numpy as np

from quadmj.errors import RenderUnavailable

__all__ = ["Canvas", "RenderUnavailable", "gl_available", "require_gl", "select_gl_backend"]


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
        canvas = Canvas(m, 8, 8)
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


def require_gl() -> None:
    """Raise ``RenderUnavailable`` (with the reason) unless rendering works here."""
    ok, reason = gl_available()
    if not ok:
        raise RenderUnavailable(f"video rendering is unavailable: {reason}")


# ----------------------------------------------------------------------------------------
# The offscreen canvas
# ----------------------------------------------------------------------------------------


def font_scale(height: int) -> int:
    """MuJoCo font scale (mjtFontScale, percent) for a frame height [px]: lines of ~4 % of it.

    100 % (18 px lines) is MuJoCo's smallest, so small frames get relatively large text.
    """
    for limit, scale in ((720, 100), (1000, 150), (1300, 200)):
        if height < limit:
            return scale
    return 250


def _no_flush() -> None:
    """``Canvas.flush`` without PyOpenGL: nothing."""


class Canvas:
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
            self.con = mujoco.MjrContext(model, font_scale(height))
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
        self._widths: dict[str, int] = {}  # text_width of the texts met so far
        self._gl_flush = None  # glFlush, looked up at the first flush

    def make_current(self) -> None:
        """Make this canvas's GL context the calling thread's current one."""
        self.gl.make_current()

    def render(self, scene) -> None:
        """Draw the scene (text and rectangles may follow, then ``read``)."""
        self.gl.make_current()
        self.mj.mjr_render(self.rect, scene, self.con)

    def flush(self) -> None:
        """Start drawing what was asked so far without waiting for it (``glFlush``): a
        software rasterizer then draws in its threads while Python goes on. Without
        PyOpenGL's GL (which MuJoCo's GL contexts use) nothing: ``read`` waits anyway."""
        if self._gl_flush is None:
            try:
                from OpenGL import GL

                self._gl_flush = GL.glFlush
            except Exception:  # no PyOpenGL for this platform: reading still works
                self._gl_flush = _no_flush
        self._gl_flush()

    def read(self) -> np.ndarray:
        """The frame [H, W, 3] uint8, top row first (a new array)."""
        self.gl.make_current()
        self.mj.mjr_readPixels(self.buf, None, self.rect, self.con)
        return self.buf[::-1].copy()

    def text_width(self, text: str) -> int:
        """Width [px] of text in the normal font (cached per text)."""
        found = self._widths.get(text)
        if found is None:
            widths = self.con.charWidth
            found = int(sum(widths[ord(c)] if ord(c) < len(widths) else widths[63] for c in text))
            if len(self._widths) < 4096:
                self._widths[text] = found
        return found

    def close(self) -> None:
        if self.gl is not None:
            with contextlib.suppress(Exception):
                self.gl.make_current()
                if self.con is not None:
                    self.con.free()
            with contextlib.suppress(Exception):
                self.gl.free()
        self.gl = self.con = None
