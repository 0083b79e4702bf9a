"""Antialiased strokes and markers on an RGB canvas (numba): what ``quadmj.chart`` paints.

Canvas: uint8 [height, width, 3], pixel (i, j) covering [j, j+1) x [i, i+1) (x right,
y down). A pixel's coverage by a stroke of width w is w/2 + 1/2 minus the distance of its
centre to the stroke's centre line, clamped to [0, 1] (a one-pixel linear ramp across the
edge); colour c (0-255) with opacity a is blended as canvas = canvas (1 - a cov) + c a cov,
rounded. Dashes follow the arc length along the polyline.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["markers", "stroke"]


@numba.njit(inline="always")
def _blend(img, i, j, r, g, b, w):
    v0, v1, v2 = float(img[i, j, 0]), float(img[i, j, 1]), float(img[i, j, 2])
    img[i, j, 0] = np.uint8(v0 + w * (r - v0) + 0.5)
    img[i, j, 1] = np.uint8(v1 + w * (g - v1) + 0.5)
    img[i, j, 2] = np.uint8(v2 + w * (b - v2) + 0.5)


_SIG = "void(u1[:, :, ::1], f8[:, ::1], f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8)"


@numba.njit(_SIG, cache=True, nogil=True)
def stroke(img, pts, r, g, b, a, width, on, off, cx0, cy0, cx1, cy1):
    """The polyline through pts [n, 2] (pixels; a non-finite point breaks it), ``width``
    pixels wide, colour (r, g, b) 0-255 with opacity a, dashed ``on`` / ``off`` pixels
    (off = 0: solid), clipped to the rectangle [cx0, cx1) x [cy0, cy1)."""
    H, W = img.shape[0], img.shape[1]
    x_lo, x_hi = max(int(np.floor(cx0)), 0), min(int(np.ceil(cx1)), W)
    y_lo, y_hi = max(int(np.floor(cy0)), 0), min(int(np.ceil(cy1)), H)
    hw = 0.5 * width
    period = on + off
    s0 = 0.0  # arc length at the segment's start
    for k in range(pts.shape[0] - 1):
        ax, ay, bx, by = pts[k, 0], pts[k, 1], pts[k + 1, 0], pts[k + 1, 1]
        if not (np.isfinite(ax) and np.isfinite(ay) and np.isfinite(bx) and np.isfinite(by)):
            s0 = 0.0
            continue
        dx, dy = bx - ax, by - ay
        L2 = dx * dx + dy * dy
        L = np.sqrt(L2)
        i0 = max(int(np.floor(min(ay, by) - hw - 1.0)), y_lo)
        i1 = min(int(np.ceil(max(ay, by) + hw + 1.0)), y_hi)
        j0 = max(int(np.floor(min(ax, bx) - hw - 1.0)), x_lo)
        j1 = min(int(np.ceil(max(ax, bx) + hw + 1.0)), x_hi)
        for i in range(i0, i1):
            py = i + 0.5
            for j in range(j0, j1):
                px = j + 0.5
                t = ((px - ax) * dx + (py - ay) * dy) / L2 if L2 > 0.0 else 0.0
                t = min(max(t, 0.0), 1.0)
                ex, ey = px - (ax + t * dx), py - (ay + t * dy)
                cov = hw + 0.5 - np.sqrt(ex * ex + ey * ey)
                if cov <= 0.0:
                    continue
                if off > 0.0 and (s0 + t * L) % period > on:
                    continue
                _blend(img, i, j, r, g, b, a * min(cov, 1.0))
        s0 += L


@numba.njit(_SIG, cache=True, nogil=True)
def markers(img, pts, r, g, b, a, size, square, _unused, cx0, cy0, cx1, cy1):
    """Filled discs (square = 0) or squares (square = 1) ``size`` pixels across, centred
    on pts [n, 2], clipped to [cx0, cx1) x [cy0, cy1) (colour as ``stroke``)."""
    H, W = img.shape[0], img.shape[1]
    x_lo, x_hi = max(int(np.floor(cx0)), 0), min(int(np.ceil(cx1)), W)
    y_lo, y_hi = max(int(np.floor(cy0)), 0), min(int(np.ceil(cy1)), H)
    h = 0.5 * size
    for k in range(pts.shape[0]):
        x, y = pts[k, 0], pts[k, 1]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        i0, i1 = max(int(np.floor(y - h - 1.0)), y_lo), min(int(np.ceil(y + h + 1.0)), y_hi)
        j0, j1 = max(int(np.floor(x - h - 1.0)), x_lo), min(int(np.ceil(x + h + 1.0)), x_hi)
        for i in range(i0, i1):
            for j in range(j0, j1):
                ex, ey = abs(j + 0.5 - x), abs(i + 0.5 - y)
                if square > 0.0:
                    cov = min(h + 0.5 - ex, h + 0.5 - ey)
                else:
                    cov = h + 0.5 - np.sqrt(ex * ex + ey * ey)
                if cov <= 0.0:
                    continue
                _blend(img, i, j, r, g, b, a * min(cov, 1.0))
