"""The hand-laid charts (quadmj.chart): ticks, pixels where the data say, PNG files."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from quadmj import chart
from quadmj.chart import Chart, nice_ticks, png_bytes


@pytest.mark.parametrize(
    ("lo", "hi"),
    [(0.0, 1.0), (-0.0105, 0.0112), (147.54036, 147.54092), (-1.5, 31.5), (0.6634, 0.6709),
     (-1e-4, 1e-4), (3.0, 3.0 + 1e-9), (-7e4, 9.1e4)],
)  # fmt: skip
def test_nice_ticks_are_round_numbers_inside_the_range(lo, hi):
    ticks = nice_ticks(lo, hi)
    assert 2 <= len(ticks) <= 6
    assert ticks[0] >= lo - 1e-12 * abs(lo) and ticks[-1] <= hi + 1e-12 * abs(hi)
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0], rtol=1e-9)
    mantissa = steps[0] / 10.0 ** np.floor(np.log10(steps[0]))
    assert min(abs(mantissa - m) for m in (1, 2, 2.5, 5, 10)) < 1e-5  # diff of ~3.0 by 2e-10
    assert np.allclose(ticks / steps[0], np.round(ticks / steps[0]), atol=1e-6)
    # the next step down would give more than 6 ticks: the coarsest round step is not wasted
    assert (hi - lo) / steps[0] > 1.0


def test_integer_ticks_and_labels():
    assert nice_ticks(-0.1, 2.1, integer=True).tolist() == [0.0, 1.0, 2.0]
    assert nice_ticks(-0.05, 0.05, integer=True).tolist() == [0.0]
    labels = chart._tick_labels(np.array([147.5404, 147.5406, 147.5408]), False)
    assert labels == ["147.5404", "147.5406", "147.5408"]  # no offset text needed
    assert chart._tick_labels(np.array([-0.005, 0.0, 0.005]), False) == ["−0.005", "0.000", "0.005"]
    assert chart._tick_labels(np.array([0.0, 0.25, 0.5]), False) == ["0.00", "0.25", "0.50"]
    assert chart._tick_labels(np.array([-5.0, 0.0, 5.0]), True) == ["1e-05", "1e+00", "1e+05"]


def test_png_bytes_decode_to_the_same_pixels(rng):
    rgba = rng.integers(0, 256, size=(37, 53, 4), dtype=np.uint8)
    img = Image.open(io.BytesIO(png_bytes(rgba, dpi=110)))
    assert img.mode == "RGB" and img.size == (53, 37)
    np.testing.assert_array_equal(np.asarray(img), rgba[:, :, :3])
    assert round(img.info["dpi"][0]) == 110


def _red(pixels: np.ndarray) -> np.ndarray:
    r, g, b = (pixels[..., i].astype(int) for i in range(3))
    return (r > 200) & (g < 80) & (b < 80)


def test_a_curve_lands_where_its_data_say_and_is_clipped_to_its_panel():
    c = Chart((4, 3), dpi=100)  # 400 x 300 pixels
    p = c.panel((0.1, 0.2, 0.8, 0.6))  # x 40..360, y (up) 60..240
    p.xlim, p.ylim = (0.0, 1.0), (0.0, 1.0)
    p.line([-1.0, 2.0], [0.25, 0.25], color="#ff0000", lw=1.0)  # runs past both edges
    img = c.render()
    assert img.shape == (300, 400, 3)
    red = _red(img)
    rows = np.flatnonzero(red.any(axis=1))
    cols = np.flatnonzero(red.any(axis=0))
    # y = 0.25 is 60 + 0.25 * 180 = 105 px up, i.e. row 300 - 105 = 195 from the top
    assert rows.min() >= 193 and rows.max() <= 197
    assert 40 <= cols.min() <= 42 and 358 <= cols.max() <= 360  # clipped at the frame


def test_log_axis_markers_and_a_legend_away_from_the_data():
    c = Chart((4, 3), dpi=100)
    p = c.panel((0.1, 0.2, 0.8, 0.6), ylog=True)
    p.xlim, p.ylim = (0.0, 1.0), (1e-6, 1.0)
    p.line([0.5], [1e-3], color="#ff0000", ls="", marker="s", label="point")
    p.line([0.0, 1.0], [1e-5, 1e-1], color="#0000ff", label="rising")
    p.legend("best")
    img = c.render()
    red = _red(img)
    near = np.zeros_like(red)
    near[135:166, 185:216] = True  # around the data marker
    rows, cols = np.nonzero(red & near)
    # log10(1e-3) = -3 is half-way up: 60 + 90 = 150 px up, row 150; x = 200
    assert abs(rows.mean() - 150) < 1.5 and abs(cols.mean() - 200) < 1.5
    # the legend's sample of the marker: in a corner the rising line does not cross
    rows, cols = np.nonzero(red & ~near)
    assert rows.size
    upper_left = rows.max() < 150 and cols.max() < 200
    lower_right = rows.min() > 150 and cols.min() > 200
    assert upper_left or lower_right
    assert p.limits() == ((0.0, 1.0), (-6.0, 0.0))


def test_chart_save_is_atomic_and_a_png(tmp_path):
    c = Chart((3, 2), title="title", dpi=80)
    p, q = c.grid(1, 2, left=0.1, right=0.95, bottom=0.2, top=0.85)
    p.line(np.arange(5.0), np.arange(5.0) ** 2, color="#1f5fbf", label="squares")
    q.line(np.arange(5.0), -np.arange(5.0), color="#d62728", ls="--")
    p.xlabel, p.ylabel = "t [s]", "x [m]"
    p.legend()
    path = c.save(tmp_path / "c.png")
    assert Image.open(path).size == (240, 160)
    assert p.limits()[0] == q.limits()[0]  # shared x
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.png"]


def test_long_curves_are_thinned_to_their_extremes_per_pixel_column(rng):
    t = np.linspace(0.0, 1.0, 100_001)
    y = np.sin(40 * t) + 0.01 * rng.standard_normal(t.size)
    y[500] = 5.0  # a spike survives
    y[70_000] = np.nan  # a gap survives
    tt, yy = chart.thin(t, y, 300)
    assert len(tt) < 1000
    assert np.nanmax(yy) == 5.0 and np.isnan(yy).sum() == 1
    assert np.nanmin(yy) == np.nanmin(y)
    assert np.all(np.diff(tt) > 0)


def test_raster_stroke_coverage_dashes_clip_and_breaks():
    from quadmj import raster

    img = np.full((20, 100, 3), 255, dtype=np.uint8)
    pts = np.array([[10.0, 10.0], [90.0, 10.0]])  # y = 10 is the boundary of rows 9 and 10
    raster.stroke(img, pts, 0.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 100.0, 20.0)
    col = img[:, 50, 0].astype(int)
    # width 3 about y = 10 covers [8.5, 11.5]: rows 9, 10 fully, rows 8, 11 by half
    assert col[9] == col[10] == 0 and col[8] == col[11] == 128
    assert np.all(col[:8] == 255) and np.all(col[12:] == 255)
    # dashed 5 on / 5 off along 80 px: 8 dashes; clipped at x = 60; a NaN breaks the line
    img[:] = 255
    raster.stroke(img, pts, 0.0, 0.0, 0.0, 1.0, 2.0, 5.0, 5.0, 0.0, 0.0, 60.0, 20.0)
    row = img[10, :, 0] < 128
    runs = np.flatnonzero(np.diff(row.astype(int)) == 1)
    assert len(runs) == 5 and not row[60:].any()  # dashes at 10, 20, ..., 50 before the clip
    img[:] = 255
    broken = np.array([[10.0, 10.0], [40.0, 10.0], [np.nan, np.nan], [60.0, 10.0], [90.0, 10.0]])
    raster.stroke(img, broken, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 100.0, 20.0)
    assert img[10, 25, 0] == 0 and img[10, 50, 0] == 255 and img[10, 75, 0] == 0


def _has_colour(img: np.ndarray, hex_colour: str, least: int = 30) -> bool:
    rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return int(np.sum(np.all(np.abs(img.astype(int) - rgb) <= 8, axis=-1))) >= least


def test_the_tracking_plots_draw_every_curve(tmp_path):
    """quadmj.track's three plots (now charts): PNGs of the expected size with each
    run's curve in its colour, the rotor limits and an off-scale bound's note."""
    from quadmj import plots

    t = np.linspace(0.0, 3.0, 301)
    x_opt = np.zeros((301, 8))
    x_opt[:, 0] = np.sin(t)
    x = x_opt + 0.05 * np.exp(-t)[:, None]
    u_opt = np.tile([0.667, 0.0], (300, 1))
    u = u_opt + 0.1 * np.exp(-t[:-1])[:, None]
    out = plots.plot_tracking(tmp_path / "tracking.png", t, x, u, x_opt, u_opt, title="T")
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (1210, 1210, 3)
    assert _has_colour(img, plots._COLORS["sys"]) and _has_colour(img, plots._COLORS["opt"])
    errors = {"run a": x - x_opt, "run b": 2 * (x - x_opt), "run c": -(x - x_opt)}
    out = plots.plot_tracking_errors(tmp_path / "errors.png", t, errors, title="E")
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (990, 1320, 3)
    assert all(_has_colour(img, c) for c in plots._CYCLE[:3])
    out = plots.plot_inputs(
        tmp_path / "inputs.png", t, u, u_opt, lower=(-1e3, -0.5), upper=(1e3, 0.5),
        rotor_max=0.667, u_cmd=u + 0.2, title="I",
    )  # fmt: skip
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (1210, 990, 3)  # four panels: the inputs and the two rotors
    assert _has_colour(img, plots._COLORS["sys"]) and _has_colour(img, plots._COLORS["bound"])
