"""The overview inset under the follow view: the whole flight from a fixed camera, small.

Its camera does not move, so what does not move is rendered once, by MuJoCo: the model's
static geoms (the floor), the sky, the grid, the reference and optimal paths and the start
and goal crosses (``Overview.background``, [h, w, 3] uint8 with its border). What moves is
drawn on a copy per frame, in pixels: the flown trail (the drone's position at every frame
so far, kept in a layer that grows by one segment per frame), the drone (its arm and link
as lines, the load a dot) and the outline of what the main view shows. Those pixels come
from ``project``, the pinhole of MuJoCo's own camera for that picture (``scene_camera``
after ``mjv_updateScene``: position, axes and frustum), so they land where MuJoCo would
draw them. About 0.2 ms per frame, against ~4.5 ms for rendering the inset with MuJoCo.
"""

from __future__ import annotations

import numpy as np

from quadmj.render.camera import camera_axes

__all__ = ["Overview", "Pinhole", "draw_polyline", "project"]


class Pinhole:
    """The projection of an ``MjvGLCamera`` into a width x height viewport, as
    ``mjr_render`` sets it up: the frustum's vertical extent (frustum_bottom ..
    frustum_top at frustum_near), its horizontal extent from the viewport's aspect around
    frustum_center. Calling it maps world points [K, 3] to pixel coordinates (column, row)
    [K, 2], row 0 at the top, pixel centres at integers + 0.5."""

    def __init__(self, glcam, width: int, height: int) -> None:
        self.pos = np.array(glcam.pos, float)
        self.axes = camera_axes(glcam)  # right, up, back
        bottom, top = float(glcam.frustum_bottom), float(glcam.frustum_top)
        half_w = 0.5 * width / height * (top - bottom)
        self.ortho = bool(glcam.orthographic)
        self.near = float(glcam.frustum_near)
        self.scale = np.array([width / (2 * half_w), -height / (top - bottom)])
        left = float(glcam.frustum_center) - half_w
        self.offset = np.array([-left * self.scale[0], top * height / (top - bottom)])

    def __call__(self, points) -> np.ndarray:
        d = (np.atleast_2d(points) - self.pos) @ self.axes
        xy = d[:, :2] if self.ortho else self.near * d[:, :2] / -d[:, 2:3]
        return xy * self.scale + self.offset


def project(glcam, points, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (column, row) [K, 2] of world points [K, 3] through glcam in a
    width x height viewport (``Pinhole``)."""
    return Pinhole(glcam, width, height)(points)


_SQUARES: dict[int, np.ndarray] = {}


def _square(width: int) -> np.ndarray:
    """[width^2, 2] pixel offsets (column, row) of a width x width square."""
    if width not in _SQUARES:
        g = np.arange(width)
        _SQUARES[width] = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    return _SQUARES[width]


def draw_polyline(img: np.ndarray, pts: np.ndarray, rgb, width: int = 1) -> None:
    """Draw a polyline through pixel coordinates pts [P, 2] (column, row) into img
    [H, W, 3] uint8 in place: every segment sampled every half pixel, each sample a
    width x width square; parts outside img are clipped."""
    pts = np.asarray(pts, float)
    if pts.shape[0] == 1:
        pts = np.vstack([pts, pts])
    a, d = pts[:-1], np.diff(pts, axis=0)
    n = np.ceil(2 * np.sqrt((d * d).sum(axis=1))).astype(int) + 1  # samples per segment
    seg = np.repeat(np.arange(len(a)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    s = (np.arange(seg.size) - first) / np.maximum(n[seg] - 1, 1)
    p = a[seg] + s[:, None] * d[seg]
    base = np.floor(p - 0.5 * (width - 1)).astype(int)  # top left of the square
    cr = (base[:, None, :] + _square(width)[None]).reshape(-1, 2)
    h, w = img.shape[:2]
    keep = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
    img[cr[keep, 1], cr[keep, 0]] = rgb


def _rgb(rgba) -> np.ndarray:
    return np.round(255 * np.asarray(rgba[:3], float)).astype(np.uint8)


class Overview:
    """The overview's pixels: ``background`` (once), then ``draw(k, ...)`` per frame.

    glcam: the inset camera as MuJoCo made it; rect: (left, bottom, w, h) [px] of the inset
    in the frame (origin bottom left, border included), border [px]; background [h, w, 3]
    uint8 (top row first); trail: the drone's positions [K, 3] at the frames, drawn up to
    frame k in trail_rgba, trail_width px wide; before: its positions [B, 3] flown before
    the first frame (a window of the flight), drawn from the start.
    """

    def __init__(
        self,
        glcam,
        rect,
        border: int,
        background,
        trail,
        trail_rgba,
        trail_width: int,
        before=None,
    ) -> None:
        self.left, self.bottom, self.w, self.h = rect
        self.border = border
        self.glcam, self.pinhole = glcam, Pinhole(glcam, self.w, self.h)
        self.trail = self.to_pixels(trail)
        self.trail_rgb, self.trail_width = _rgb(trail_rgba), trail_width
        self.background = background
        self.base = background.copy()  # with the trail flown before the first frame
        if before is not None and len(before):
            pts = np.vstack([self.to_pixels(before), self.trail[:1]])
            draw_polyline(self.base, pts, self.trail_rgb, trail_width)
        self.layer, self.drawn = self.base.copy(), 0  # the trail drawn up to frame drawn - 1

    def to_pixels(self, points) -> np.ndarray:
        """(column, row) [K, 2] of world points [K, 3] in the inset (its own pixels)."""
        return self.pinhole(points)

    def draw(self, frame: np.ndarray, k: int, lines) -> None:
        """Paste the overview at frame k into frame [H, W, 3] (top row first), with lines
        [(points [P, 3], rgba, width px)] drawn over the trail (the drone, the outline)."""
        if k < self.drawn:  # frames asked out of order: start the trail again
            self.layer, self.drawn = self.base.copy(), 0
        if k >= self.drawn:
            lo = max(self.drawn - 1, 0)
            draw_polyline(self.layer, self.trail[lo : k + 1], self.trail_rgb, self.trail_width)
            self.drawn = k + 1
        img = self.layer.copy()
        for points, rgba, width in lines:
            draw_polyline(img, self.to_pixels(points), _rgb(rgba), width)
        b = self.border  # the border stays on top
        if b:
            img[:b], img[-b:], img[:, :b], img[:, -b:] = (
                self.background[:b],
                self.background[-b:],
                self.background[:, :b],
                self.background[:, -b:],
            )
        top = frame.shape[0] - self.bottom - self.h
        frame[top : top + self.h, self.left : self.left + self.w] = img
