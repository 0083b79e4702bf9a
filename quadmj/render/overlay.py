"""The frame's 2-D layer: the text box (time, labels, verdict, error), the colour legend,
and where the close-up inset goes. Drawn with MuJoCo's own 2-D calls (``mjr_rectangle``,
``mjr_text``) in the frame's GL pass, after the 3-D scene.

Layout (pixels, origin bottom left, ``pad`` = a third of a text line): the text box top
left, the legend bottom right, the inset bottom, just left of the legend.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

__all__ = ["Glyphs", "Overlay", "inset_rect"]

RGBA_BOX = (0.10, 0.12, 0.16, 0.62)  # overlay boxes
RGB_TEXT, RGB_KEY = (1.0, 1.0, 1.0), (0.72, 0.78, 0.86)
RGB_GOOD, RGB_BAD = (0.45, 0.90, 0.45), (1.0, 0.45, 0.40)  # a verdict: tracked / not


class Overlay:
    """Text boxes on a ``backend.Canvas``; ``legend``: (name, rgba) colour swatches.

    ``draw(rows)`` paints them with MuJoCo's 2-D calls in the current GL pass;
    ``composite(image, rows)`` paints the same pixels into a frame read back from the
    canvas, with numpy: MuJoCo's font is a bitmap (each glyph a fixed mask, placed at
    integer advances), so its glyphs are rendered once (``Glyphs``) and copied. On a
    software rasterizer each ``mjr_text`` costs ~0.3 ms; the whole overlay in numpy ~0.3 ms.
    """

    def __init__(self, canvas, legend: Sequence[tuple[str, np.ndarray]]) -> None:
        import mujoco

        self.mj = mujoco
        self.canvas = canvas
        self.legend = list(legend)
        ch = canvas.con.charHeight
        self.pad, self.gap, self.lead = max(2, ch // 3), max(4, ch // 2), max(1, ch // 6)
        self.glyphs: Glyphs | None = None
        self._legend_ops: list[tuple] | None = None  # the legend's layout: the same each frame

    def legend_width(self) -> int:
        """Width [px] of the legend box: padding, a swatch, a gap and the longest name."""
        if not self.legend:
            return 0
        ch = self.canvas.con.charHeight
        names = max(self.canvas.text_width(n) for n, _ in self.legend)
        return 2 * self.pad + 2 * ch + self.gap + names

    def layout(self, rows: Sequence[tuple[str, str]]) -> list[tuple]:
        """What the overlay paints, in order: ("box", (left, bottom, w, h), rgba),
        ("text", text, (x, y), rgb) with (x, y) the text's lower left pixel, and
        ("rect", (left, bottom, w, h), rgb) opaque; pixels from the bottom left."""
        ops = self._box(list(rows), top=True)
        if self.legend:
            if self._legend_ops is None:
                self._legend_ops = self._box([(name, None) for name, _ in self.legend], top=False)
            ops += self._legend_ops
        return ops

    def _box(self, rows: list[tuple[str, str | None]], *, top: bool) -> list[tuple]:
        """A translucent text box: top left (key, value rows) or bottom right (the legend)."""
        canvas = self.canvas
        W, H = canvas.width, canvas.height
        ch = canvas.con.charHeight
        pad, gap, lead = self.pad, self.gap, self.lead
        line_h = ch + lead
        if top:
            col1 = max(canvas.text_width(key) for key, _ in rows)
            col2 = max(canvas.text_width(value or "") for _, value in rows)
            w = 2 * pad + col1 + gap + col2
        else:  # legend: a swatch then the name
            col1 = 2 * ch
            w = self.legend_width()
        h = 2 * pad + len(rows) * line_h - lead
        left, bottom = (pad, H - h - pad) if top else (W - w - pad, pad)
        ops: list[tuple] = [("box", (left, bottom, w, h), RGBA_BOX)]
        swatches = []
        colours = dict(self.legend)
        for i, (key, value) in enumerate(rows):
            y = bottom + h - pad - (i + 1) * line_h + lead  # bottom of row i [px]
            x1 = left + pad
            x2 = x1 + col1 + gap
            if top:
                ops.append(("text", key, (x1, y), RGB_KEY))
                ops.append(("text", value or "", (x2, y), _value_colour(key, value or "")))
            else:
                ops.append(("text", key, (x2, y), RGB_TEXT))
                thick = max(2, ch // 6)
                rgb = tuple(float(c) for c in colours[key][:3])
                swatches.append(("rect", (x1, y + (ch - thick) // 2, col1, thick), rgb))
        return ops + swatches

    def draw(self, rows: Sequence[tuple[str, str]], ops: list[tuple] | None = None) -> None:
        """The text box (key, value rows) top left, then the legend bottom right, in GL
        (ops: their ``layout``, when made already)."""
        mujoco = self.mj
        box = None
        for op in self.layout(rows) if ops is None else ops:
            if op[0] == "box":
                # mjr_rectangle sets the viewport to its rectangle and mjr_text places
                # text relative to the current viewport: the box, then its text.
                box = mujoco.MjrRect(*op[1])
                mujoco.mjr_rectangle(box, *op[2])
            elif op[0] == "text":
                self._text(box, op[1], *op[2], op[3])
            else:
                mujoco.mjr_rectangle(mujoco.MjrRect(*op[1]), *op[2], 1.0)

    def can_composite(self, ops: list[tuple]) -> bool:
        """Whether ``composite`` paints what ``draw`` would: every box inside the frame
        (MuJoCo's text outside its viewport follows other rules) and printable ASCII."""
        W, H = self.canvas.width, self.canvas.height
        for op in ops:
            if op[0] == "text":
                if not all(32 <= ord(c) <= 126 for c in op[1]):
                    return False
            else:
                left, bottom, w, h = op[1]
                if left < 0 or bottom < 0 or left + w > W or bottom + h > H:
                    return False
        return True

    def composite(self, image: np.ndarray, ops: list[tuple]) -> None:
        """The pixels of ``draw`` for the ``layout`` ops (``can_composite``) painted into
        image [H, W, 3] uint8 (top row first) in place: the boxes blended as GL blends them
        (to 1 level of 255), the glyphs as MuJoCo draws them. The glyphs are rendered with
        the canvas at the first call: after a frame was read, before the next is drawn."""
        self.make_glyphs()
        gl = image[::-1]  # rows from the bottom, as GL counts them
        for op in ops:
            if op[0] == "text":
                self.glyphs.paint(gl, op[1], *op[2], op[3])
                continue
            left, bottom, w, h = op[1]
            part = gl[max(bottom, 0) : max(bottom + h, 0), max(left, 0) : max(left + w, 0)]
            if op[0] == "box":  # GL's blend: a * box + (1 - a) * picture, per channel
                lut = _blend_table(op[2])
                for c in range(3):
                    part[..., c] = lut[c][part[..., c]]
            else:
                part[:] = np.rint(np.asarray(op[2]) * 255).astype(np.uint8)

    def make_glyphs(self) -> None:
        """Render the glyphs ``composite`` copies (once), drawing over the canvas: call it
        after a frame was read and before the next is drawn."""
        if self.glyphs is None:
            self.glyphs = Glyphs(self.canvas)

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


class Glyphs:
    """MuJoCo's normal font as masks: each printable ASCII character rendered once with
    ``mjr_text`` (white on black, in a box viewport as ``Overlay.draw`` uses it) and read
    back; ``paint`` copies them at the font's advances (``con.charWidth``). Other
    characters are painted as MuJoCo's "?"."""

    _FIRST, _LAST = 32, 126
    _MARGIN = 4  # px around each glyph's advance box, for overhangs

    def __init__(self, canvas) -> None:
        import mujoco

        canvas.make_current()
        con = canvas.con
        self.advance = [int(con.charWidth[c]) for c in range(self._LAST + 1)]
        ch, m = con.charHeight, self._MARGIN
        cell_w = max(self.advance[self._FIRST :]) + 2 * m
        cell_h = ch + 2 * m
        cols = max(1, canvas.width // cell_w)
        rows = max(1, canvas.height // cell_h)
        codes = list(range(self._FIRST, self._LAST + 1))
        self.masks: dict[int, tuple[np.ndarray, int, int]] = {}
        self._strings: dict[str, tuple[np.ndarray, int, int]] = {}
        for first in range(0, len(codes), cols * rows):
            batch = codes[first : first + cols * rows]
            where = []
            mujoco.mjr_rectangle(canvas.rect, 0.0, 0.0, 0.0, 1.0)
            for i, code in enumerate(batch):
                left, bottom = (i % cols) * cell_w, (i // cols) * cell_h
                box = mujoco.MjrRect(left, bottom, cell_w, cell_h)
                mujoco.mjr_rectangle(box, 0.0, 0.0, 0.0, 1.0)
                mujoco.mjr_text(
                    mujoco.mjtFont.mjFONT_NORMAL, chr(code), con, m / cell_w, m / cell_h, 1, 1, 1
                )
                where.append((code, left, bottom))
            gl = canvas.read()[::-1]
            for code, left, bottom in where:
                cell = gl[bottom : bottom + cell_h, left : left + cell_w].max(axis=2) > 127
                rr, cc = np.nonzero(cell)
                if rr.size == 0:  # a space
                    self.masks[code] = (np.zeros((0, 0), bool), 0, 0)
                    continue
                r0, c0 = rr.min(), cc.min()
                mask = cell[r0 : rr.max() + 1, c0 : cc.max() + 1]
                self.masks[code] = (mask, int(c0) - m, int(r0) - m)  # offsets from (x, y)

    def text_mask(self, text: str) -> tuple[np.ndarray, int, int]:
        """(mask [h, w] bool, dx, dy): the pixels of text placed at (x, y) are
        mask's, its row 0 at y + dy (rows upwards) and column 0 at x + dx. Cached."""
        found = self._strings.get(text)
        if found is not None:
            return found
        parts, x = [], 0
        for c in text:
            code = ord(c) if self._FIRST <= ord(c) <= self._LAST else ord("?")
            mask, dx, dy = self.masks[code]
            if mask.size:
                parts.append((mask, x + dx, dy))
            x += self.advance[code]
        if not parts:
            found = (np.zeros((0, 0), bool), 0, 0)
        else:
            c0 = min(p[1] for p in parts)
            r0 = min(p[2] for p in parts)
            c1 = max(p[1] + p[0].shape[1] for p in parts)
            r1 = max(p[2] + p[0].shape[0] for p in parts)
            out = np.zeros((r1 - r0, c1 - c0), bool)
            for mask, dx, dy in parts:
                out[dy - r0 : dy - r0 + mask.shape[0], dx - c0 : dx - c0 + mask.shape[1]] |= mask
            found = (out, c0, r0)
        if len(self._strings) < 4096:
            self._strings[text] = found
        return found

    def paint(self, gl: np.ndarray, text: str, x: int, y: int, rgb) -> None:
        """Text with its lower left corner at pixel (x, y) into gl [H, W, 3] (row 0 at the
        bottom), in colour rgb [0..1]."""
        mask, dx, dy = self.text_mask(text)
        if not mask.size:
            return
        colour = np.rint(np.asarray(rgb, float) * 255).astype(np.uint8)
        H, W = gl.shape[:2]
        r0, c0 = y + dy, x + dx
        r1, c1 = r0 + mask.shape[0], c0 + mask.shape[1]
        if r0 >= 0 and c0 >= 0 and r1 <= H and c1 <= W:
            gl[r0:r1, c0:c1][mask] = colour
        else:  # partly outside: clip
            rs, cs = np.nonzero(mask)
            rs, cs = rs + r0, cs + c0
            ok = (rs >= 0) & (rs < H) & (cs >= 0) & (cs < W)
            gl[rs[ok], cs[ok]] = colour


@functools.cache
def _blend_table(rgba: tuple[float, float, float, float]) -> np.ndarray:
    """[3, 256] uint8: channel value v covered by rgba -> rint(a * 255 rgb + (1 - a) v)."""
    v = np.arange(256.0)
    a = rgba[3]
    return np.rint(np.outer(255.0 * a * np.asarray(rgba[:3]), np.ones(256)) + (1 - a) * v).astype(
        np.uint8
    )


def _value_colour(key: str, value: str):
    """The verdict row in green when "tracked", red otherwise; other values white."""
    if key == "verdict":
        return RGB_GOOD if value.split(" ")[0] == "tracked" else RGB_BAD
    return RGB_TEXT


def inset_rect(
    width: int, height: int, *, scale: float, pad: int, legend_width: int
) -> tuple[int, int, int, int, int] | None:
    """(left, bottom, w, h, border) [px] of the close-up inset in a width x height frame,
    border included: ``scale`` of the frame, at the bottom with the legend's margin ``pad``,
    just left of the legend (the bottom left corner is where the report's flights start,
    with the load hanging into it). None when the frame is too narrow for it (~200 px with
    the legend)."""
    w = max(1, round(scale * width))
    h = max(1, round(scale * height))
    border = max(1, round(width / 320))
    w, h = w + 2 * border, h + 2 * border
    right = width - pad - (legend_width + pad if legend_width else 0)
    if right - w < pad:
        return None
    return right - w, pad, w, h, border
