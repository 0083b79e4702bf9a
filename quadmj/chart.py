"""Fast charts: panels of curves laid out by hand and painted without matplotlib.

A matplotlib ``Figure`` of ten ``Axes`` costs ~0.3 s to build and draw here (most of it
the axes' tick machinery: every tick is a few artists, laid out on every draw), and
importing matplotlib's Agg backend ~0.25 s more. The report's plots need only curves,
markers, a grid, tick labels, axis labels, a title and a legend per panel, so ``Chart``
lays those out once and paints them itself: antialiased strokes and markers by a compiled
rasterizer (``quadmj.raster``), texts by FreeType through Pillow in matplotlib's default
font (DejaVu Sans), each text rendered once per process.

Coordinates: a panel's rectangle is (left, bottom, width, height) in fractions of the
chart; data are mapped through the panel's limits (linearly, or by log10 with ``ylog``).
Limits follow the data with 5 % margins (as matplotlib's) unless set; ticks are at most ~6
round numbers per axis (1, 2, 2.5, 5 times a power of ten; decades on a log axis).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import struct
import zlib
from typing import NamedTuple

import numpy as np

from quadmj.io import atomic_path

__all__ = ["Chart", "Panel", "nice_ticks", "png_bytes"]

_GRID = "#b0b0b0"
_EDGE = "#000000"
_FONT_SIZE = 10.0  # points: tick labels, axis labels
_TITLE_SIZE = 12.0
_TICK_LEN = 3.5  # points
#: rendered texts, (text, size, rotation, colour, dpi) -> (image, origin, -, metrics)
_TEXT_CACHE: dict[tuple, tuple] = {}
_FONTS: dict[tuple, object] = {}
_PIL_FONTS: dict[tuple, object] = {}


def nice_ticks(lo: float, hi: float, *, most: int = 6, integer: bool = False) -> np.ndarray:
    """Round tick values in [lo, hi]: steps of 1, 2, 2.5 or 5 times a power of ten, at most
    ``most`` of them (``integer``: whole-number steps only)."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return np.array([lo]) if np.isfinite(lo) else np.array([])
    raw = (hi - lo) / max(most - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    for mult in (1.0, 2.0, 2.5, 5.0, 10.0):
        step = mult * mag
        if integer and (step < 1.0 or mult == 2.5):
            continue
        if (hi - lo) / step <= most - 1 + 1e-9:
            break
    if integer:
        step = max(step, 1.0)
    first = math.ceil(lo / step - 1e-9)
    ticks = (first + np.arange(math.floor(hi / step + 1e-9) - first + 1)) * step
    return np.where(np.abs(ticks) < 1e-12 * step, 0.0, ticks)


def _tick_labels(ticks: np.ndarray, log: bool) -> list[str]:
    if log:
        return [f"{10.0**v:.0e}" for v in ticks]
    if len(ticks) < 2:
        return [f"{v:g}" for v in ticks]
    step = float(np.min(np.diff(ticks)))
    big = float(np.max(np.abs(ticks)))
    if big >= 1e5 or 0 < big < 1e-4:
        digits = max(0, math.ceil(math.log10(big / step) - 1e-9))
        return [f"{v:.{digits}e}" if v else "0" for v in ticks]
    decimals = max(0, -math.floor(math.log10(step) + 1e-9))
    if any(abs(round(v, decimals) - v) > 1e-9 * step for v in ticks):
        decimals += 1  # a step of 2.5 10^k
    return [f"{v:.{decimals}f}".replace("-", "−") for v in ticks]


@dataclasses.dataclass
class _Item:
    kind: str  # "line", "hline", "vline"
    x: np.ndarray
    y: np.ndarray
    color: str
    lw: float
    ls: str
    marker: str | None
    label: str | None
    zorder: float
    alpha: float


class Panel:
    """One rectangle of a ``Chart``: curves, a grid, ticks, labels and a legend."""

    def __init__(
        self,
        rect: tuple[float, float, float, float],
        *,
        title: str | None = None,
        xlabel: str | None = None,
        ylabel: str | None = None,
        ylog: bool = False,
        integer_x: bool = False,
        xticklabels: bool = True,
    ) -> None:
        self.rect = rect
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel
        self.ylog, self.integer_x, self.xticklabels = ylog, integer_x, xticklabels
        self.items: list[_Item] = []
        self.notes: list[tuple[float, float, str, str, float]] = []
        self.xlim: tuple[float, float] | None = None
        self.ylim: tuple[float, float] | None = None
        self.legend_loc: str | None = None
        self.legend_size = 8.0
        self.share: list[Panel] = [self]  # panels with the same x limits

    def line(
        self,
        x,
        y,
        *,
        color: str,
        lw: float = 1.5,
        ls: str = "-",
        marker: str | None = None,
        label: str | None = None,
        zorder: float = 2.0,
        alpha: float = 1.0,
    ) -> None:
        """A curve (ls '-', '--', ':' or '' for markers only; marker 'o', 's' or None)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.shape != y.shape or x.ndim != 1:
            raise ValueError(f"x and y must be 1-d of one length, got {x.shape}, {y.shape}")
        self.items.append(_Item("line", x, y, color, lw, ls, marker, label, zorder, alpha))

    def hline(self, y: float, **style) -> None:
        """A horizontal line across the panel at y (style as ``line``)."""
        self._rule("hline", y, style)

    def vline(self, x: float, **style) -> None:
        """A vertical line across the panel at x (style as ``line``)."""
        self._rule("vline", x, style)

    def _rule(self, kind: str, value: float, style: dict) -> None:
        v = np.array([float(value)])
        item = _Item(
            kind,
            v,
            v,
            style.pop("color"),
            style.pop("lw", 1.0),
            style.pop("ls", "-"),
            None,
            style.pop("label", None),
            style.pop("zorder", 2.0),
            style.pop("alpha", 1.0),
        )
        if style:
            raise TypeError(f"unknown style {sorted(style)}")
        self.items.append(item)

    def note(self, fx: float, fy: float, text: str, *, color: str = _EDGE, size: float = 8.0):
        """Text with its top-left corner at (fx, fy), fractions of the panel."""
        self.notes.append((fx, fy, text, color, size))

    def legend(self, loc: str = "best", *, size: float = 8.0) -> None:
        """A legend of the labelled items: 'best' (the corner with the least data), or
        'upper left', 'upper right', 'lower left', 'lower right'."""
        self.legend_loc, self.legend_size = loc, size

    # -- limits ------------------------------------------------------------------------

    def _y(self, y: np.ndarray) -> np.ndarray:
        if not self.ylog:
            return y
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(y > 0, np.log10(np.where(y > 0, y, 1.0)), np.nan)

    def _data_range(self, axis: str) -> tuple[float, float]:
        lo, hi = np.inf, -np.inf
        for it in self.items:
            if axis == "x":
                if it.kind == "hline":
                    continue
                vals = [it.x]
            else:
                if it.kind == "vline":
                    continue
                vals = [self._y(it.y)]
            for v in vals:
                v = v[np.isfinite(v)]
                if v.size:
                    lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
        return lo, hi

    @staticmethod
    def _pad(lo: float, hi: float) -> tuple[float, float]:
        if not np.isfinite(lo):
            return 0.0, 1.0
        if hi - lo <= 1e-12 * max(abs(lo), abs(hi), 1e-300):
            half = 0.05 * abs(lo) if lo else 1.0
            return lo - half, hi + half
        pad = 0.05 * (hi - lo)
        return lo - pad, hi + pad

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((x0, x1), (y0, y1)) as drawn (y in log10 units for ``ylog``)."""
        if self.xlim is not None:
            xl = self.xlim
        else:
            ranges = [p._data_range("x") for p in self.share]
            xl = self._pad(min(r[0] for r in ranges), max(r[1] for r in ranges))
        if self.ylim is not None:
            yl = tuple(self._y(np.asarray(self.ylim, dtype=float)))
        else:
            yl = self._pad(*self._data_range("y"))
        return xl, yl  # type: ignore[return-value]


class Chart:
    """A PNG of panels. ``size``: (width, height) in inches; ``dpi``: pixels per inch."""

    def __init__(self, size: tuple[float, float], *, title: str | None = None, dpi: float = 110):
        self.size, self.title, self.dpi = size, title, dpi
        self.panels: list[Panel] = []

    def panel(self, rect: tuple[float, float, float, float], **options) -> Panel:
        """A new panel at ``rect`` (fractions of the chart; options of ``Panel``)."""
        p = Panel(rect, **options)
        self.panels.append(p)
        return p

    def grid(
        self,
        rows: int,
        cols: int,
        *,
        left: float,
        right: float,
        bottom: float,
        top: float,
        hspace: float = 0.1,
        wspace: float = 0.2,
        height_ratios=None,
        sharex: bool = True,
    ) -> list[Panel]:
        """rows x cols panels, row by row; ``hspace``, ``wspace``: gaps as fractions of the
        mean panel height and width (as matplotlib's ``subplots_adjust``). With ``sharex``
        all panels have the same x limits and only the bottom row shows x tick labels."""
        ratios = np.ones(rows) if height_ratios is None else np.asarray(height_ratios, float)
        w = (right - left) / (cols + wspace * (cols - 1))
        h_mean = (top - bottom) / (rows + hspace * (rows - 1))
        heights = ratios / ratios.mean() * h_mean
        panels, y_top = [], top
        for r in range(rows):
            for c in range(cols):
                rect = (left + c * w * (1 + wspace), y_top - heights[r], w, heights[r])
                panels.append(self.panel(rect, xticklabels=not sharex or r == rows - 1))
            y_top -= heights[r] + hspace * h_mean
        if sharex:
            for p in panels:
                p.share = panels
        return panels

    def render(self) -> np.ndarray:
        """The chart's pixels, uint8 [height, width, 3] (RGB)."""
        return _Painter(self).paint()

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Render and write the PNG atomically (``png_bytes``)."""
        data = png_bytes(self.render(), dpi=self.dpi)
        path = pathlib.Path(path)
        with atomic_path(path, ".png") as tmp:
            tmp.write_bytes(data)
        return path


def png_bytes(rgba: np.ndarray, *, dpi: float | None = None) -> bytes:
    """An RGB PNG of ``rgba`` (uint8 [height, width, 3 or 4]; alpha dropped): rows
    unfiltered, deflated at zlib level 1 (plots are mostly flat colour: ~1.6x faster to
    write than Pillow's adaptive filters at the same level, files ~10 % larger)."""
    h, w = rgba.shape[:2]
    if rgba.shape[2] == 4:
        rgba = rgba[:, :, :3]
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # a filter byte (0: none) per row
    raw[:, 1:] = rgba.reshape(h, 3 * w)
    body = zlib.compress(raw, 1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    head = chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))  # 8-bit RGB
    if dpi:
        ppm = round(dpi / 0.0254)
        head += chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1))
    return b"\x89PNG\r\n\x1a\n" + head + chunk(b"IDAT", body) + chunk(b"IEND", b"")


class _Pen(NamedTuple):
    """How to stroke: colour (r, g, b) 0-255, opacity, width and dashes (on, off; (0, 0):
    solid) in pixels, clip (x, y, w, h) in pixels with y up (None: the whole chart)."""

    rgb: tuple[float, float, float]
    alpha: float
    width: float
    dashes: tuple[float, float]
    clip: tuple[float, float, float, float] | None


class _Painter:
    """Paints one ``Chart`` on a float RGB canvas: strokes and markers by the compiled
    antialiased rasterizer of ``quadmj.raster``, texts by FreeType (Pillow) in
    matplotlib's default font. Methods take display coordinates: pixels, y up. (No
    matplotlib: importing its Agg backend cost as much as drawing the four plots of
    ``quadmj optimize`` on it.)"""

    def __init__(self, chart: Chart) -> None:
        from quadmj import raster

        self.raster = raster
        self.chart = chart
        self.W = round(chart.size[0] * chart.dpi)
        self.H = round(chart.size[1] * chart.dpi)
        self.px = chart.dpi / 72.0  # pixels per point
        self.canvas = np.full((self.H, self.W, 3), 255, dtype=np.uint8)

    # -- primitives ----------------------------------------------------------------------

    def gc(self, color, lw=1.0, ls="-", alpha=1.0, clip=None) -> _Pen:
        """A pen: ``lw`` in points, ``ls`` '-', '--' or ':' (matplotlib's dash lengths)."""
        unit = lw * self.px
        dashes = {"--": (3.7 * unit, 1.6 * unit), ":": (1.0 * unit, 1.65 * unit)}
        return _Pen(_rgb(color), alpha, unit, dashes.get(ls, (0.0, 0.0)), clip)

    def _clip(self, g: _Pen) -> tuple[float, float, float, float]:
        if g.clip is None:
            return 0.0, 0.0, float(self.W), float(self.H)
        x, y, w, h = g.clip
        return x, self.H - (y + h), x + w, self.H - y  # top-down

    def _down(self, xy: np.ndarray) -> np.ndarray:
        """Pixels with y up -> the canvas's (y down), C-contiguous float64 [n, 2]."""
        out = np.array(xy, dtype=np.float64, order="C", ndmin=2)
        out[:, 1] = self.H - out[:, 1]
        return out

    def path(self, g: _Pen, xy: np.ndarray) -> None:
        """A polyline through xy [n, 2] (broken at non-finite points)."""
        if g.width > 0:
            self.raster.stroke(self.canvas, self._down(xy), *g.rgb, g.alpha, g.width,
                               *g.dashes, *self._clip(g))  # fmt: skip

    def segments(self, g: _Pen, segs: list[tuple[float, float, float, float]]) -> None:
        """Straight segments (x0, y0, x1, y1), as one polyline broken between them."""
        if segs:
            xy = np.full((3 * len(segs), 2), np.nan)
            xy[0::3] = [s[:2] for s in segs]
            xy[1::3] = [s[2:] for s in segs]
            self.path(g, xy)

    def rect(self, x: float, y: float, w: float, h: float, color, alpha: float) -> None:
        """Fill the rectangle [x, x+w] x [y, y+h] (pixels, y up; whole pixels)."""
        j0, j1 = max(round(x), 0), min(round(x + w), self.W)
        i0, i1 = max(round(self.H - y - h), 0), min(round(self.H - y), self.H)
        self._blend(i0, i1, j0, j1, np.float32(alpha), color)

    def _blend(self, i0: int, i1: int, j0: int, j1: int, weight, color) -> None:
        """canvas[i0:i1, j0:j1] += weight (colour - canvas), rounded (weight 0-1)."""
        region = self.canvas[i0:i1, j0:j1].astype(np.float32)
        region += weight * (np.asarray(_rgb(color), dtype=np.float32) - region)
        self.canvas[i0:i1, j0:j1] = (region + 0.5).astype(np.uint8)

    def markers(self, it: _Item, xy: np.ndarray, clip, size: float = 6.0) -> None:
        """Filled markers ('o' or 's', ``size`` points across) at the points xy [n, 2]."""
        g = self.gc(it.color, 1.0, alpha=it.alpha, clip=clip)
        square = 1.0 if it.marker == "s" else 0.0
        self.raster.markers(self.canvas, self._down(xy), *g.rgb, g.alpha, size * self.px,
                            square, 0.0, *self._clip(g))  # fmt: skip

    def text_size(self, s: str, size: float) -> tuple[float, float, float]:
        """(width, height, descent) in pixels."""
        return self.glyphs(s, size, 0)[2]

    def glyphs(self, s: str, size: float, rot: int):
        """``s`` rendered once per process by FreeType (Pillow) in matplotlib's default
        font: (coverage [h, w] 0-1, the baseline origin in it (x, y from the top),
        (width, height, descent) in pixels); tick labels repeat across panels and charts."""
        key = (s, size, rot, self.chart.dpi)
        if key in _TEXT_CACHE:
            return _TEXT_CACHE[key]
        from PIL import Image, ImageDraw

        font = _font(size, self.chart.dpi)
        x0, y0, x1, y1 = font.getbbox(s, anchor="ls")  # from the baseline origin, y down
        metrics = (float(x1 - x0), float(y1 - y0), float(max(y1, 0)))
        m = 2  # margin, pixels
        mask = Image.new("L", (x1 - x0 + 2 * m, y1 - y0 + 2 * m), 0)
        bx, by = m - x0, m - y0
        ImageDraw.Draw(mask).text((bx, by), s, font=font, fill=255, anchor="ls")
        if rot:  # reading upwards: (x, y) -> (y, W - x)
            W = mask.size[0]
            mask = mask.transpose(Image.Transpose.ROTATE_90)
            bx, by = by, W - bx
        cover = np.asarray(mask, dtype=np.float32) / 255.0
        _TEXT_CACHE[key] = (cover, (bx, by), metrics)
        return _TEXT_CACHE[key]

    def text(
        self, x, y, s, *, size=_FONT_SIZE, ha="left", va="baseline", rot=0, color=_EDGE
    ) -> None:
        """``s`` anchored at (x, y) (pixels, y up): ha left/center/right, va
        top/center/baseline/bottom; rot 0 or 90 (reading upwards)."""
        cover, (ox, oy), (w, h, d) = self.glyphs(s, size, rot)
        along = {"left": 0.0, "center": -0.5 * w, "right": -w}[ha]
        across = {"top": -(h - d), "center": -0.5 * (h - 2 * d), "baseline": 0.0, "bottom": d}[va]
        if rot == 0:  # baseline origin at (x + along, y + across)
            bx, by = x + along, y + across
        else:  # baseline (vertical) at x - across, starting at y + along
            bx, by = x - across, y + along
        top, left = round(self.H - by - oy), round(bx - ox)
        i0, j0 = max(top, 0), max(left, 0)
        i1 = min(top + cover.shape[0], self.H)
        j1 = min(left + cover.shape[1], self.W)
        if i1 > i0 and j1 > j0:
            self._blend(i0, i1, j0, j1, cover[i0 - top : i1 - top, j0 - left : j1 - left, None],
                        color)  # fmt: skip

    # -- the chart -----------------------------------------------------------------------

    def paint(self) -> np.ndarray:
        for p in self.chart.panels:
            self.panel(p)
        if self.chart.title:
            self.text(0.5 * self.W, self.H - 0.005 * self.H - 2, self.chart.title,
                      size=_TITLE_SIZE, ha="center", va="top")  # fmt: skip
        return self.canvas

    def panel(self, p: Panel) -> None:
        L, B, Wf, Hf = p.rect
        x0, y0, w, h = L * self.W, B * self.H, Wf * self.W, Hf * self.H
        (xa, xb), (ya, yb) = p.limits()
        sx, sy = w / (xb - xa), h / (yb - ya)

        def to_px(x, y):
            return np.column_stack([x0 + (x - xa) * sx, y0 + (y - ya) * sy])

        xt = nice_ticks(xa, xb, most=6, integer=p.integer_x)
        yt = nice_ticks(ya, yb, most=6, integer=p.ylog)
        xt = xt[(xt >= xa) & (xt <= xb)]
        yt = yt[(yt >= ya) & (yt <= yb)]
        # grid
        grid = [(x0 + (v - xa) * sx, y0, x0 + (v - xa) * sx, y0 + h) for v in xt]
        grid += [(x0, y0 + (v - ya) * sy, x0 + w, y0 + (v - ya) * sy) for v in yt]
        self.segments(self.gc(_GRID, 0.8, alpha=0.3), grid)
        # data, by z-order
        clip = (x0, y0, w, h)
        for it in sorted(p.items, key=lambda it: it.zorder):
            self.item(p, it, to_px, clip, (xa, xb), (ya, yb))
        # frame and ticks
        frame = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h], [x0, y0]])
        self.path(self.gc(_EDGE, 0.8), frame)
        tl = _TICK_LEN * self.px
        ticks = [(x0 + (v - xa) * sx, y0, x0 + (v - xa) * sx, y0 - tl) for v in xt]
        ticks += [(x0, y0 + (v - ya) * sy, x0 - tl, y0 + (v - ya) * sy) for v in yt]
        self.segments(self.gc(_EDGE, 0.8), ticks)
        pad = 3.5 * self.px
        if p.xticklabels:
            for v, s in zip(xt, _tick_labels(xt, False)):
                self.text(x0 + (v - xa) * sx, y0 - tl - pad, s, ha="center", va="top")
        widest = 0.0
        for v, s in zip(yt, _tick_labels(yt, p.ylog)):
            self.text(x0 - tl - pad, y0 + (v - ya) * sy, s, ha="right", va="center")
            widest = max(widest, self.text_size(s, _FONT_SIZE)[0])
        if p.ylabel:
            self.text(
                x0 - tl - 2 * pad - widest, y0 + 0.5 * h, p.ylabel, ha="center", va="bottom", rot=90
            )
        if p.xlabel:
            below = tl + pad + (self.text_size("0", _FONT_SIZE)[1] + pad if p.xticklabels else 0)
            self.text(x0 + 0.5 * w, y0 - below, p.xlabel, ha="center", va="top")
        if p.title:
            self.text(
                x0 + 0.5 * w,
                y0 + h + 6 * self.px,
                p.title,
                size=_TITLE_SIZE,
                ha="center",
                va="baseline",
            )
        for fx, fy, s, color, size in p.notes:
            self.text(x0 + fx * w, y0 + fy * h, s, size=size, va="top", color=color)
        if p.legend_loc:
            self.legend(p, to_px, clip)

    def item(self, p: Panel, it: _Item, to_px, clip, xl, yl) -> None:
        if it.kind == "hline":
            y = float(p._y(it.y)[0])
            xy = to_px(np.array(xl), np.array([y, y]))
        elif it.kind == "vline":
            xy = to_px(np.array([it.x[0]] * 2), np.array(yl))
        else:
            x, y = thin(it.x, p._y(it.y), clip[2])
            xy = to_px(x, y)
        if it.ls:
            self.path(self.gc(it.color, it.lw, it.ls, it.alpha, clip), xy)
        if it.marker:
            self.markers(it, xy, clip)

    def legend(self, p: Panel, to_px, clip) -> None:
        entries = [it for it in p.items if it.label]
        if not entries:
            return
        size = p.legend_size
        px = self.px
        line_w, gap, pad = 22 * px, 6 * px, 4 * px
        row_h = max(self.text_size("Hg", size)[1] for _ in (0,)) + 2.5 * px
        text_w = max(self.text_size(it.label, size)[0] for it in entries)
        bw, bh = pad * 2 + line_w + gap + text_w, pad * 2 + row_h * len(entries)
        x0, y0, w, h = clip
        inset = 5 * px
        corners = {
            "upper left": (x0 + inset, y0 + h - inset - bh),
            "upper right": (x0 + w - inset - bw, y0 + h - inset - bh),
            "lower left": (x0 + inset, y0 + inset),
            "lower right": (x0 + w - inset - bw, y0 + inset),
        }
        if p.legend_loc == "best":
            bx, by = min(corners.values(), key=lambda c: self._covered(p, to_px, c, bw, bh))
        else:
            bx, by = corners[p.legend_loc]
        box = np.array([[bx, by], [bx + bw, by], [bx + bw, by + bh], [bx, by + bh], [bx, by]])
        self.rect(bx, by, bw, bh, "white", 0.8)
        self.path(self.gc("#cccccc", 0.8, alpha=0.8), box)
        for i, it in enumerate(entries):
            yc = by + bh - pad - (i + 0.5) * row_h
            seg = np.array([[bx + pad, yc], [bx + pad + line_w, yc]])
            if it.ls:
                self.path(self.gc(it.color, it.lw, it.ls, it.alpha), seg)
            if it.marker:
                self.markers(it, seg.mean(axis=0, keepdims=True), None)
            self.text(bx + pad + line_w + gap, yc, it.label, size=size, va="center")

    @staticmethod
    def _covered(p: Panel, to_px, corner, bw, bh) -> int:
        """How many (thinned) data points fall in a legend box at ``corner``."""
        bx, by = corner
        count = 0
        for it in p.items:
            if it.kind != "line":
                continue
            x, y = thin(it.x, p._y(it.y), 200)
            xy = to_px(x, y)
            inside = (xy[:, 0] >= bx) & (xy[:, 0] <= bx + bw) & (xy[:, 1] >= by)
            count += int(np.count_nonzero(inside & (xy[:, 1] <= by + bh)))
        return count


def _rgb(color) -> tuple[float, float, float]:
    """(r, g, b) 0-255 of a colour name or '#rrggbb'."""
    from PIL import ImageColor

    r, g, b = ImageColor.getrgb(color)[:3]
    return float(r), float(g), float(b)


def _font(size: float, dpi: float):
    """Pillow's FreeType face of DejaVu Sans (matplotlib's default font, from its data
    folder, found without importing matplotlib) at ``size`` points."""
    key = (size, dpi)
    if key not in _FONTS:
        import importlib.util

        from PIL import ImageFont

        spec = importlib.util.find_spec("matplotlib")
        folder = pathlib.Path(next(iter(spec.submodule_search_locations or [])))
        ttf = folder / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        _FONTS[key] = ImageFont.truetype(str(ttf), size * dpi / 72.0)
    return _FONTS[key]


def thin(x: np.ndarray, y: np.ndarray, width_px: float):
    """(x, y) with at most ~2 samples per pixel column: the min and max of each bin, in
    order (what a line at that resolution shows anyway). Curves of fewer than ~10 samples
    per column are returned as they are (Agg simplifies those paths itself)."""
    n = len(y)
    bins = max(int(width_px), 1)
    if n <= 10 * bins:
        return x, y
    size = -(-n // bins)
    rows = -(-n // size)
    finite = np.isfinite(y)
    lo = np.full(rows * size, np.inf)
    hi = np.full(rows * size, -np.inf)
    lo[:n] = np.where(finite, y, np.inf)
    hi[:n] = np.where(finite, y, -np.inf)
    base = np.arange(rows) * size
    i_lo = np.minimum(base + np.argmin(lo.reshape(rows, size), axis=1), n - 1)
    i_hi = np.minimum(base + np.argmax(hi.reshape(rows, size), axis=1), n - 1)
    idx = np.unique(np.concatenate([[0], i_lo, i_hi, [n - 1], np.flatnonzero(~finite)]))
    return x[idx], y[idx]
