"""quadmj.show: the README's notebook snippet in a fresh process (mujoco imported first,
no MUJOCO_GL, no display), decoded frames with the desired and optimal paths."""

from __future__ import annotations

import base64
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()

# the video's colours (quadmj.render): reference magenta, optimal bluish green
REF_RGB, OPT_RGB = (204, 46, 133), (0, 158, 115)

RUNNER = r"""
import ast, sys
src = open(sys.argv[1]).read()
tree = ast.parse(src)
last = tree.body.pop()  # the cell's last expression is what Jupyter displays
ns = {}
exec(compile(tree, "README.md", "exec"), ns)
value = eval(compile(ast.Expression(last.value), "README.md", "eval"), ns)
print("MUJOCO_GL", __import__("os").environ.get("MUJOCO_GL"))
print(value._repr_html_())
"""


def _gl_or_skip():
    from quadmj import render

    ok, reason = render.gl_available()
    if not ok:
        pytest.skip(reason)


def _last_frame(mp4: pathlib.Path) -> np.ndarray:
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(gen)
    w, h = meta["size"]
    last = None
    for frame in gen:
        last = frame
    return np.frombuffer(last, np.uint8).reshape(h, w, 3)


def _pixels_near(frame: np.ndarray, rgb, tol: int = 40) -> int:
    return int(np.sum(np.all(np.abs(frame.astype(int) - rgb) <= tol, axis=2)))


def _show_in_fresh_process(args: list[str], cwd: pathlib.Path) -> tuple[str, np.ndarray]:
    """Run ``python args`` without MUJOCO_GL or a display; it must succeed without a
    traceback and print the inline video's HTML: (its stdout, the video's last frame)."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    proc = subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "GLFWError" not in proc.stderr
    data = re.search(r"base64,([A-Za-z0-9+/=]+)", proc.stdout).group(1)
    mp4 = cwd / "shown.mp4"
    mp4.write_bytes(base64.b64decode(data))
    return proc.stdout, _last_frame(mp4)


def test_readme_notebook_snippet_runs_in_any_import_order(tmp_path):
    _gl_or_skip()
    snippet = re.search(r"### In Jupyter\n.*?```python\n(.+?)\n```", README, re.S).group(1)
    assert snippet.splitlines()[0].startswith("import mujoco")  # mujoco first: the hard case
    (tmp_path / "cell.py").write_text(snippet)
    stdout, frame = _show_in_fresh_process(["-c", RUNNER, str(tmp_path / "cell.py")], tmp_path)
    assert "MUJOCO_GL None" in stdout  # mujoco was imported with its default
    assert frame.shape == (480, 640, 3)
    assert _pixels_near(frame, REF_RGB) > 200  # the desired path (and its legend entry)
    assert _pixels_near(frame, OPT_RGB) > 200  # the optimal path


def test_show_in_process_and_without_ipython(tmp_path, monkeypatch):
    _gl_or_skip()
    import quadmj
    from quadmj.notebook import InlineVideo
    from quadmj.render import VideoOptions

    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1] = t, 0.5 * t
    np.savez(tmp_path / "closed_loop.npz", t=t, x=x)  # no reference, no optimum
    small = VideoOptions(width=160, height=120, fps=10)
    shown = quadmj.show(tmp_path, options=small, video=tmp_path / "plain.mp4")
    assert "base64," in shown._repr_html_()
    frame = _last_frame(tmp_path / "plain.mp4")
    assert frame.shape == (120, 160, 3) and _pixels_near(frame, REF_RGB) == 0
    monkeypatch.setitem(sys.modules, "IPython.display", None)  # IPython not installed
    fallback = quadmj.show(tmp_path / "closed_loop.npz", options=small)
    assert isinstance(fallback, InlineVideo)
    assert fallback._repr_html_().startswith("<video") and fallback.path.is_file()


def test_show_rejects_what_is_not_a_run(tmp_path):
    import quadmj
    from quadmj.errors import InputError

    with pytest.raises(InputError, match="holds no closed_loop.npz"):
        quadmj.show(tmp_path)
    with pytest.raises(InputError, match="show expects a TrackRun"):
        quadmj.show(42)


CELLS = {
    # quadmj first, nothing else: show imports quadmj.render, which picks the backend
    # before mujoco loads, and renders in this process
    "quadmj first": (
        "import os, sys, quadmj\n"
        "assert 'quadmj.render' not in sys.modules and 'mujoco' not in sys.modules\n"
        "video = quadmj.show(PATH)\n"
        "assert os.environ['MUJOCO_GL'] == 'egl'\n"
    ),
    # mujoco after quadmj, before show: glfw without a display, show renders elsewhere
    "mujoco between": (
        "import os, quadmj, mujoco\n"
        "video = quadmj.show(PATH)\n"
        "assert 'MUJOCO_GL' not in os.environ\n"
    ),
}


@pytest.mark.parametrize("order", sorted(CELLS))
def test_show_works_from_a_plain_import_quadmj(tmp_path, order):
    """``import quadmj; quadmj.show(path)`` with no other import, in a fresh process
    without MUJOCO_GL or a display, whichever of quadmj and mujoco comes first."""
    _gl_or_skip()
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1] = t, 0.5 * t
    np.savez(tmp_path / "closed_loop.npz", t=t, x=x, x_ref=x)
    script = f"PATH = {str(tmp_path / 'closed_loop.npz')!r}\n{CELLS[order]}"
    script += "print(video._repr_html_())\n"
    _, frame = _show_in_fresh_process(["-c", script], tmp_path)
    assert frame.shape == (480, 640, 3) and _pixels_near(frame, REF_RGB) > 100
