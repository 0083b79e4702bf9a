"""MP4 encoding and reading back: H.264 (yuv420p) through an ``ffmpeg`` process.

The ffmpeg is the system's, else the one shipped in the ``imageio-ffmpeg`` wheel. Frames
go to it as raw RGB through a pipe that quadmj owns (widened to hold a frame), so
rendering and encoding run in parallel; the file appears under its final name only when
complete (``quadmj.io.atomic_path``).
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import queue
import re
import shutil
import subprocess
import sys
import threading
from collections.abc import Iterable
from typing import Any

import numpy as np

from quadmj.checks import is_real
from quadmj.errors import InputError
from quadmj.io import atomic_path
from quadmj.render.backend import RenderUnavailable
from quadmj.render.options import VideoOptions, check_options

__all__ = ["check_output", "ffmpeg_exe", "probe_video", "write_video"]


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


def check_output(path) -> pathlib.Path:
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


def _widen_pipe(pipe, frame_bytes: int) -> None:
    """Let our pipe to ffmpeg hold a whole frame (Linux), so a write rarely waits for it:
    the default 64 KiB pipe makes every frame a dozen round trips between the processes.
    Best effort (silently nothing where F_SETPIPE_SZ does not exist or is refused)."""
    if not sys.platform.startswith("linux"):
        return
    import fcntl

    setpipe = getattr(fcntl, "F_SETPIPE_SZ", 1031)
    for size in (2 * frame_bytes, frame_bytes, 1 << 20):
        with contextlib.suppress(OSError, ValueError):
            fcntl.fcntl(pipe.fileno(), setpipe, size)
            return


def _raw(frame: np.ndarray) -> memoryview:
    """The frame's bytes for the pipe, without a copy when it is C-contiguous."""
    return memoryview(np.ascontiguousarray(frame)).cast("B")


def _check_frame(frame) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise InputError(f"frames must be uint8 arrays [H, W, 3], got {frame.dtype} {frame.shape}")
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        raise InputError(f"frames must have even sizes for yuv420p, got {w}x{h}")
    return frame


def write_video(
    path,
    frames: Iterable[np.ndarray],
    *,
    fps: float | None = None,
    options: VideoOptions = VideoOptions(),
    fresh: bool = False,
) -> pathlib.Path:
    """Encode frames [H, W, 3] uint8 to an H.264 (yuv420p) MP4 at path, atomically.

    fps: frames per second (default ``options.fps``); crf and preset from options. Frames
    stream as raw RGB through a pipe to an ``ffmpeg`` process (so it encodes while the next
    frames render) writing a temporary file beside path (``quadmj.io.atomic_path``), which
    replaces path only once ffmpeg has finished: on any error or KeyboardInterrupt ffmpeg is
    stopped, the temporary file deleted and the exception re-raised. Returns the final path.
    fresh: every frame is a new array that nobody changes once it is yielded (as quadmj's
    renderers make them): then a thread writes each one to the pipe while the next renders.
    """
    options = check_options(options)
    fps = options.fps if fps is None else fps
    if not is_real(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps!r}")
    final = check_output(path)
    iterator = iter(frames)
    try:
        first = next(iterator, None)
        if first is None:
            raise InputError("write_video got no frames; expected at least one [H, W, 3] image")
        first = _check_frame(first)
        h, w = first.shape[:2]
        with atomic_path(final, ".mp4") as tmp:
            _encode(tmp, first, iterator, fps=float(fps), options=options, fresh=fresh)
    except BaseException:
        close = getattr(iterator, "close", None)
        if close is not None:  # release the renderer of a generator we were given
            with contextlib.suppress(Exception):
                close()
        raise
    return final


def _encode(
    tmp: pathlib.Path, first: np.ndarray, rest, *, fps: float, options, fresh: bool = False
) -> None:
    """Run ffmpeg on raw RGB frames from a pipe into tmp (MP4, H.264, yuv420p)."""
    h, w = first.shape[:2]
    cmd = [
        ffmpeg_exe(),
        "-y",
        "-hide_banner",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{w}x{h}",
        "-r",
        f"{fps:.12g}",
        "-i",
        "-",
        "-an",
        "-c:v",
        "libx264",
        "-crf",
        f"{float(options.crf):g}",
        "-pix_fmt",
        "yuv420p",
        *_encoder_args(options, w, h),
        str(tmp),
    ]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdin is not None and proc.stderr is not None
    try:
        _widen_pipe(proc.stdin, first.nbytes)
        try:
            with _Writer(proc.stdin, fresh) as write:
                write(first)
                for frame in rest:
                    frame = np.asarray(frame)
                    if frame.shape != first.shape or frame.dtype != np.uint8:
                        raise ValueError(
                            f"frame sizes do not match: {frame.dtype} {frame.shape} after "
                            f"{first.dtype} {first.shape}"
                        )
                    if not write(frame):
                        break
            proc.stdin.close()
        except BrokenPipeError:
            pass  # ffmpeg stopped: its return code and message below say why
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            raise RenderUnavailable(
                f"video encoding failed (ffmpeg exit {proc.returncode}): "
                f"{' '.join(err.split())[-300:]}"
            )
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    finally:
        with contextlib.suppress(OSError):
            proc.stdin.close()
        proc.stderr.close()


class _Writer:
    """Frames to a pipe: written at once, or (threaded) queued for a thread that writes
    them while the caller makes the next (at most two waiting). Calling it returns False
    once the pipe broke (the reader stopped); leaving the block waits for the writes and
    raises what the thread met (BrokenPipeError included)."""

    def __init__(self, pipe, threaded: bool) -> None:
        self.pipe, self.error = pipe, None
        self.queue: queue.Queue | None = queue.Queue(maxsize=2) if threaded else None
        self.thread = None
        if threaded:
            self.thread = threading.Thread(target=self._run, name="quadmj-video-writer")
            self.thread.daemon = True
            self.thread.start()

    def _run(self) -> None:
        while (frame := self.queue.get()) is not None:
            if self.error is None:
                try:
                    self.pipe.write(_raw(frame))
                except BaseException as exc:  # kept for the caller; the queue still drains
                    self.error = exc

    def __call__(self, frame: np.ndarray) -> bool:
        if self.queue is None:
            self.pipe.write(_raw(frame))
            return True
        if self.error is not None:
            return False
        self.queue.put(frame)
        return True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.thread is not None:
            self.queue.put(None)
            self.thread.join()
            if self.error is not None and exc[0] is None:
                raise self.error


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
