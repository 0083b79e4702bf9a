"""Benchmark: render and encode a 30 s flight to MP4, as ``quadmj render NPZ`` does.

Usage:
  python benchmarks/bench_render.py [closed_loop.npz] [--width 640] [--height 480] [--fps 30]
      [--out DIR] [--shadows off] [--inset on] [--repeat 1] [--camera follow]

Each run films the npz through ``quadmj.runs.render_files``, the function ``quadmj render``
calls: the run's model (its MJCF and mismatch), its labels and verdict, its inputs u and
rotor limit (thrust arrows, saturated rotors red), so it measures the user's case; only
the interpreter's start and imports of the command are not in the figure (~1 s).
The npz (optional; ``quadmj track --task 2 --no-video`` writes
runs/track-task2-lqr-mujoco/closed_loop.npz) holds t [N], x [N, 8] and optionally x_opt,
x_ref [N, 8], u, rotor_max; without it a plausible flight is synthesized (and filmed from
a temporary npz): hover at (0, 0), a poly5 move of (xp, yp) to (2, 1) between t = 10 s and
20 s with a swinging load (alpha) and roll (theta), hover at (2, 1) until 30 s.
Settings: each of --shadows (default off, as ``quadmj render``; ``off,on`` measures what
shadows cost) times each of --inset (``--inset off,on``: what the inset costs), the whole
list run --repeat times in turn, so that a slow spell of a shared machine hits every
setting alike (then the median, min and max wall time of each follow).
Prints, per run: frames, render ms/frame (the time spent producing frames), how long the
renderer waited for the encoder (pipe writes and the final flush), the encoder's CPU time
and the share of it that overlapped rendering, total wall time and the file size.
Target on the 2-core CPU of the CI machine: a 30 s video in <= 10 s wall.
"""

from __future__ import annotations

import argparse
import pathlib
import resource
import sys
import tempfile
import time

import numpy as np

from quadmj import render  # before anything imports mujoco: it chooses MUJOCO_GL


def poly5(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """10 s^3 - 15 s^4 + 6 s^5 on s clipped to [0, 1], and its derivative d/ds."""
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4


def synthetic_flight(duration: float = 30.0, dt: float = 0.01) -> dict:
    """t [N], x [N, 8], x_ref [N, 8], x_opt [N, 8] (and labels) of a 0 -> (2, 1) transfer."""
    t = np.arange(0.0, duration + dt / 2, dt)
    t0, t1 = 10.0, 20.0

    def move(lag: float, swing: float) -> np.ndarray:
        p, dp = poly5((t - t0 - lag) / (t1 - t0))
        x = np.zeros((t.size, 8))
        x[:, 0], x[:, 1] = 2.0 * p, 1.0 * p
        x[:, 4], x[:, 5] = 2.0 * dp / (t1 - t0), dp / (t1 - t0)
        s = (t - t0 - lag) / (t1 - t0)
        envelope = np.where((s > 0) & (s < 1), np.sin(np.pi * np.clip(s, 0, 1)), 0.0)
        envelope += np.where(s >= 1, np.exp(-4.0 * (s - 1)) * 0.3, 0.0)  # decaying swing
        x[:, 2] = swing * envelope * np.sin(2 * np.pi * 1.1 * (t - t0))
        x[:, 3] = -0.6 * swing * envelope * np.sin(2 * np.pi * 0.5 * (t - t0))
        x[:, 6], x[:, 7] = np.gradient(x[:, 2], t), np.gradient(x[:, 3], t)
        return x

    return {
        "t": t,
        "x": move(0.12, 0.2),
        "x_opt": move(0.0, 0.15),
        "x_ref": move(0.0, 0.0),
        "controller": "LQR",
        "plant": "synthetic",
    }


def bench(npz: pathlib.Path, options: render.VideoOptions, out: pathlib.Path) -> dict[str, float]:
    """Render + encode npz once as ``quadmj render`` does (``runs.render_files``), the
    frames timed on their way to ``write_video``; timings [s] and sizes."""
    from quadmj import runs
    from quadmj.render import frames as frames_module

    write_video = frames_module.write_video
    t_render = 0.0
    t_consumer = 0.0  # between yields: pipe writes to ffmpeg (blocked while it is behind)
    count = 0

    def timed(frames):
        nonlocal t_render, t_consumer, count
        mark = time.perf_counter()
        try:
            for frame in frames:
                now = time.perf_counter()
                t_render += now - mark
                yield frame
                count += 1
                mark = time.perf_counter()
                t_consumer += mark - now
        finally:
            frames.close()

    def timed_write(path, frames, **kwargs):
        return write_video(path, timed(frames), **kwargs)

    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    frames_module.write_video = timed_write  # the same frames and encoder, timed
    try:
        runs.render_files([npz], out, options=options)
    finally:
        frames_module.write_video = write_video
    wall = time.perf_counter() - start
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    encoder_cpu = (children1.ru_utime - children0.ru_utime) + (
        children1.ru_stime - children0.ru_stime
    )
    tail = wall - t_render - t_consumer  # setup + the encoder finishing after the last frame
    waited = t_consumer + tail
    return {
        "frames": count,
        "render_ms": 1e3 * t_render / max(count, 1),
        "waited": waited,
        "encoder_cpu": encoder_cpu,
        "overlap": max(0.0, 1.0 - waited / encoder_cpu) if encoder_cpu > 0 else float("nan"),
        "wall": wall,
        "size_mb": out.stat().st_size / 1e6,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("npz", nargs="?", type=pathlib.Path, help="closed_loop.npz (optional)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--out", type=pathlib.Path, default=None, help="keep the videos here")
    parser.add_argument("--shadows", default="off", help="settings to run (default off)")
    parser.add_argument("--inset", default="on", help="close-up settings to run (default on)")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each setting (default 1)")
    parser.add_argument("--preset", default=None, help="x264 preset (default: VideoOptions')")
    parser.add_argument(
        "--camera", default=None, help="main view: follow (default) or a camera of the model"
    )
    parser.add_argument(
        "--crf", type=float, default=None, help="H.264 CRF (default: VideoOptions')"
    )
    args = parser.parse_args(argv)

    ok, reason = render.gl_available()
    if not ok:
        print(f"cannot benchmark: {reason}", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        npz = args.npz
        if npz is None:
            npz = pathlib.Path(tmp) / "synthetic.npz"
            np.savez(npz, **synthetic_flight())
        with np.load(npz) as z:
            t = z["t"]
        source = str(args.npz) if args.npz else "synthetic poly5 flight"
        print(f"{source}: {float(t[-1] - t[0]):g} s, {len(t)} samples; {reason}")
        return _run(args, npz, tmp)


def _run(args, npz: pathlib.Path, tmp: str) -> int:
    defaults = render.VideoOptions()
    print(
        f"{args.width}x{args.height} at {args.fps:g} fps, camera "
        f"{args.camera or defaults.camera}, H.264 yuv420p, preset "
        f"{args.preset or defaults.preset}, crf {args.crf or defaults.crf:g}"
    )
    outdir = args.out or pathlib.Path(tmp)
    outdir.mkdir(parents=True, exist_ok=True)
    given = (("preset", args.preset), ("crf", args.crf), ("camera", args.camera))
    codec = {k: v for k, v in given if v is not None}
    settings = [
        (s.strip() == "on", i.strip() == "on")
        for s in args.shadows.split(",")
        for i in args.inset.split(",")
    ]
    walls: dict[tuple[bool, bool], list[float]] = {key: [] for key in settings}
    for _ in range(max(1, args.repeat)):
        for shadows, inset in settings:
            options = render.VideoOptions(
                width=args.width,
                height=args.height,
                fps=args.fps,
                shadows=shadows,
                inset=inset,
                **codec,
            )
            name = f"shadows {_on(shadows):3}, inset {_on(inset):3}"
            out = outdir / f"bench_shadows_{_on(shadows)}_inset_{_on(inset)}.mp4"
            r = bench(npz, options, out)
            walls[shadows, inset].append(r["wall"])
            verdict = "OK" if r["wall"] <= 10.0 else "over the 10 s budget"
            print(
                f"{name}: {r['frames']} frames, render {r['render_ms']:.1f} ms/frame, "
                f"waited for encoder {r['waited']:.2f} s (encoder CPU "
                f"{r['encoder_cpu']:.2f} s, {100 * r['overlap']:.0f} % overlapped), total "
                f"{r['wall']:.2f} s wall [{verdict}], {r['size_mb']:.2f} MB -> {out.name}"
            )
    if args.repeat > 1:
        for (shadows, inset), w in walls.items():
            print(
                f"shadows {_on(shadows)}, inset {_on(inset)}: median {np.median(w):.2f} s "
                f"wall, min {min(w):.2f}, max {max(w):.2f} over {len(w)} runs"
            )
    return 0


def _on(flag: bool) -> str:
    return "on" if flag else "off"


if __name__ == "__main__":
    sys.exit(main())
