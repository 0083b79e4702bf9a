"""How a flight is filmed (``VideoOptions``), when its frames are (``frame_times``), and the
checks of what is filmed (states, times, inputs, labels).

Frames are taken from *simulation time*, not physics steps: frame k shows time
t[0] + k / fps, the state linearly interpolated between samples, for
k = 0 .. floor(D fps) with D = t[-1] - t[0], so a flight gives ``floor(D fps) + 1`` frames
and both ends are shown when D fps is an integer (a 30 s flight at 30 fps: 901 frames).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from quadmj.checks import NU, NX, is_int, is_real
from quadmj.errors import InputError

__all__ = [
    "VideoOptions",
    "check_flight",
    "check_inputs",
    "check_labels",
    "check_options",
    "frame_times",
]

X264_PRESETS = (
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


@dataclasses.dataclass(frozen=True, kw_only=True)
class VideoOptions:
    """How a flight is filmed and encoded.

    Attributes:
      width, height: frame size [px], positive and even (H.264 yuv420p halves the chroma).
      fps: frames per second of simulation time [1/s].
      camera: ``"follow"`` (default): a view that follows the drone and its load smoothly,
        0.8 m of the report's plane high (``quadmj.render.camera``), so that the drone is
        ~100 px wide at 640 x 480; else the name of a camera in the model (``"side"``:
        fixed, frames the whole of the report's flights, the drone ~30 px wide;
        ``"track"``: rigidly at the drone).
      shadows: shadow mapping. Off by default: on a 2-core CPU (Mesa llvmpipe) it adds ~12 ms
        per frame at 640x480, so a 30 s video takes ~18 s instead of ~7 s, over the 10 s
        budget.
      reflection: the floor's mirror image (renders the scene twice; ~+5 ms per frame).
      skybox: draw the model's skybox. Off by default: a software rasterizer spends ~3 ms
        per frame (8 ms of CPU) on it; a flat backdrop of the sky's colour stands in.
      antialias: multisample count of the offscreen buffer (0 = none; 4 looks smoother but
        costs ~2.5x the render time on a software rasterizer).
      show_paths: draw the reference, optimal and flown paths, and the target markers.
      overlay: draw the text box (time, labels, tracking error) and the colour legend.
      inset: a picture-in-picture view, bordered, at the bottom of the frame left of the
        legend. Under the follow view: an overview of the whole flight from the model's
        ``"side"`` camera (every path, the grid, the part the main view shows outlined).
        Under a camera of the model: a close-up of the drone and its load from its
        ``"track"`` camera (it keeps the drone at a fixed spot; of the paths only the
        target rings), where the report's flights never go. Skipped, silently, when the
        model has no such camera, when ``camera`` is that camera itself (it would repeat
        the frame), and when the frame is too narrow to hold it beside the legend (at 0.3:
        below ~210 px wide).
      inset_scale: the inset's size as a fraction of the frame's, in (0, 0.5]: 0.3 gives
        192 x 144 px in a 640 x 480 frame.
      crf: H.264 constant rate factor, 0 (lossless) .. 51 (worst); ~18-23 is visually clean.
      preset: x264 speed preset (``ultrafast`` .. ``veryslow``). ``ultrafast`` by default:
        at the same crf it is the closest to the rendered frames (an 8 s piece of task 2:
        PSNR 51.7 dB, SSIM 0.9969, against 45.9 dB, 0.9935 with ``veryfast``) for ~40 %
        of the encoder's CPU time, in a file ~4x larger (~0.2 MB per second of video).
      speed: playback speed, > 0: 2.0 plays 2 s of simulation per second of video (half
        the frames to render).
      window: (t0, t1) [s], film only that part of the flight (None: all of it).
      thrust_arrows: with the applied inputs given, an arrow per rotor along the drone's
        axis, its length the rotor's thrust (0.36 m per N), red when saturated.
      grid: a 0.5 m grid behind the flight in the plane of the report (with the paths),
        and start and goal markers at the desired path's ends.
    """

    width: int = 640
    height: int = 480
    fps: float = 30.0
    camera: str = "follow"
    shadows: bool = False
    reflection: bool = False
    skybox: bool = False
    antialias: int = 0
    show_paths: bool = True
    overlay: bool = True
    inset: bool = True
    inset_scale: float = 0.3
    crf: float = 20.0
    preset: str = "ultrafast"
    speed: float = 1.0
    window: tuple[float, float] | None = None
    thrust_arrows: bool = True
    grid: bool = True

    def __post_init__(self) -> None:
        if not is_real(self.speed) or self.speed <= 0:
            raise InputError(f"VideoOptions.speed must be a positive number, got {self.speed!r}")
        if self.window is not None:
            try:
                w = tuple(float(v) for v in self.window)
            except (TypeError, ValueError):
                w = ()
            if len(w) != 2 or not all(map(math.isfinite, w)) or w[0] >= w[1]:
                raise InputError(
                    f"VideoOptions.window must be (t0, t1) [s] with t0 < t1, got {self.window!r}"
                )
            object.__setattr__(self, "window", w)
        for name in ("width", "height"):
            v = getattr(self, name)
            if not is_int(v) or v <= 0 or v % 2:
                raise InputError(
                    f"VideoOptions.{name} must be a positive even integer (H.264 with yuv420p "
                    f"needs even sizes), got {v!r}"
                )
        if not is_real(self.fps) or not math.isfinite(self.fps) or self.fps <= 0:
            raise InputError(f"VideoOptions.fps must be a positive number, got {self.fps!r}")
        if not isinstance(self.camera, str) or not self.camera:
            raise InputError(f"VideoOptions.camera must be a camera name, got {self.camera!r}")
        for name in (
            "shadows",
            "reflection",
            "skybox",
            "show_paths",
            "overlay",
            "inset",
            "thrust_arrows",
            "grid",
        ):
            if not isinstance(getattr(self, name), bool):
                raise InputError(
                    f"VideoOptions.{name} must be True or False, got {getattr(self, name)!r}"
                )
        if not is_int(self.antialias) or not 0 <= self.antialias <= 16:
            raise InputError(
                f"VideoOptions.antialias must be an integer sample count in 0..16, "
                f"got {self.antialias!r}"
            )
        scale = self.inset_scale
        if not is_real(scale) or not math.isfinite(scale) or not 0 < scale <= 0.5:
            raise InputError(
                f"VideoOptions.inset_scale must be a number in (0, 0.5] (the inset's size as a "
                f"fraction of the frame's), got {scale!r}"
            )
        if not is_real(self.crf) or not 0 <= self.crf <= 51:
            raise InputError(f"VideoOptions.crf must be a number in 0..51, got {self.crf!r}")
        if self.preset not in X264_PRESETS:
            raise InputError(
                f"VideoOptions.preset must be one of {', '.join(X264_PRESETS)}, got {self.preset!r}"
            )


def frame_times(
    t, fps: float, *, speed: float = 1.0, window: tuple[float, float] | None = None
) -> np.ndarray:
    """Times [s] of the video frames of samples at t [N]: t0 + k speed / fps for
    k = 0 .. floor(D fps / speed), D = t1 - t0, with [t0, t1] = [t[0], t[-1]] (or its part
    inside ``window``); a one-sample flight gives one frame.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise InputError(f"t must be a non-empty array [N] of times [s], got shape {t.shape}")
    if not is_real(fps) or not math.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps!r}")
    t0, t1 = float(t[0]), float(t[-1])
    if window is not None:
        if window[0] > t1 or window[1] < t0:
            raise InputError(
                f"the window {window[0]:g}..{window[1]:g} s is outside the flight "
                f"({t0:g}..{t1:g} s)"
            )
        t0, t1 = max(t0, window[0]), min(t1, window[1])
    rate = fps / speed  # frames per second of simulation time
    count = math.floor((t1 - t0) * rate * (1.0 + _FPS_TOL) + _FPS_TOL) + 1
    return np.minimum(t0 + np.arange(count) / rate, t1)


def check_flight(x, t, x_ref=None, x_opt=None, *, where: str = "") -> tuple:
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


def check_labels(labels) -> dict[str, str]:
    if labels is None:
        return {}
    if not isinstance(labels, Mapping):
        raise InputError(
            f"labels must be a dict like {{'controller': 'LQR'}}, got {type(labels).__name__}"
        )
    return {str(k): str(v) for k, v in labels.items()}


def check_inputs(
    u, rotor_max, n: int, *, where: str = ""
) -> tuple[np.ndarray | None, float | None]:
    """Applied inputs u [N-1 or N, 2] (Fs, Fd) [N] of a flight of n samples, and the
    per-rotor thrust limit rotor_max [N] (> 0, or None)."""
    pre = f"{where}: " if where else ""
    if rotor_max is not None:
        if not is_real(rotor_max) or not math.isfinite(rotor_max) or rotor_max <= 0:
            raise InputError(
                f"{pre}rotor_max must be a positive thrust [N] per rotor, got {rotor_max!r}"
            )
        rotor_max = float(rotor_max)
    if u is None:
        return None, rotor_max
    try:
        u = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{pre}u must be a numeric array, got {type(u).__name__}") from None
    if u.ndim != 2 or u.shape[1] != NU or u.shape[0] not in (max(n - 1, 1), n):
        raise InputError(
            f"{pre}u must be the applied inputs [N-1, 2] = [{max(n - 1, 1)}, 2] (Fs, Fd) of "
            f"the {n} states, got shape {u.shape}"
        )
    if not np.all(np.isfinite(u)):
        raise InputError(f"{pre}u must be finite")
    return u, rotor_max


def check_options(options) -> VideoOptions:
    """``options`` if it is a ``VideoOptions``, else InputError."""
    if not isinstance(options, VideoOptions):
        raise InputError(f"options must be a VideoOptions, got {type(options).__name__}")
    return options
