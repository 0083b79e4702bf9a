"""The frame's 2-D layer: the text box (time, labels, verdict, error), the colour legend,
and where the close-up inset goes. Drawn with MuJoCo's own 2-D calls (``mjr_rectangle``,
``mjr_text``) in the frame's GL pass, after the 3-D scene.

Layout (pixels, origin bottom left, ``pad`` = a third of a text line): the text box top
left, the legend bottom right, the inset bottom, just left of the legend.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["Overlay", "inset_rect"]

RGBA_BOX = (0.10, 0.12, 0.16, 0.62)  # overlay boxes
RGB_TEXT, RGB_KEY = (1.0, 1.0, 1.0), (0.72, 0.78, 0.86)
RGB_GOOD, RGB_BAD = (0.45, 0.90, 0.45), (1.0, 0.45, 0.40)  # a verdict: tracked / not


class Overlay:
    """Text boxes on a ``backend.Canvas``; ``legend``: (name, rgba) colour swatches."""

    def __init__(self, canvas, legend: Sequence[tuple[str, np.ndarray]]) -> None:
        import mujoco

        self.mj = mujoco
        self.canvas = canvas
        self.legend = list(legend)
        ch = canvas.con.charHeight
        self.pad, self.gap, self.lead = max(2, ch // 3), max(4, ch // 2), max(1, ch // 6)

    def legend_width(self) -> int:
        """Width [px] of the legend box: padding, a swatch, a gap and the longest name."""
        if not self.legend:
            return 0
        ch = self.canvas.con.charHeight
        names = max(self.canvas.text_width(n) for n, _ in self.legend)
        return 2 * self.pad + 2 * ch + self.gap + names

    def draw(self, rows: Sequence[tuple[str, str]]) -> None:
        """The text box (key, value rows) top left, then the legend bottom right."""
        self._box(list(rows), top=True)
        if self.legend:
            self._box([(name, None) for name, _ in self.legend], top=False)

    def _box(self, rows: list[tuple[str, str | None]], *, top: bool) -> None:
        """A translucent text box: top left (key, value rows) or bottom right (the legend)."""
        mujoco, canvas = self.mj, self.canvas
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
        box = mujoco.MjrRect(pad if top else W - w - pad, H - h - pad if top else pad, w, h)
        # mjr_rectangle sets the viewport to its rectangle and mjr_text places text relative
        # to the current viewport, so: the box, then all text (relative to it), then swatches.
        mujoco.mjr_rectangle(box, *RGBA_BOX)
        swatches = []
        for i, (key, value) in enumerate(rows):
            y = box.bottom + h - pad - (i + 1) * line_h + lead  # bottom of row i [px]
            x1 = box.left + pad
            x2 = x1 + col1 + gap
            if top:
                self._text(box, key, x1, y, RGB_KEY)
                self._text(box, value or "", x2, y, _value_colour(key, value or ""))
            else:
                self._text(box, key, x2, y, RGB_TEXT)
                thick = max(2, ch // 6)
                swatches.append((mujoco.MjrRect(x1, y + (ch - thick) // 2, col1, thick), key))
        colours = dict(self.legend)
        for rect, key in swatches:
            r, g, b = (float(c) for c in colours[key][:3])
            mujoco.mjr_rectangle(rect, r, g, b, 1.0)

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
