"""The follow view (the default main camera) and the overview inset under it.

References independent of the renderer's own code: the Gaussian's transfer function and
its exactness on straight lines (the smoothing), MuJoCo's camera as ``mjv_updateScene``
puts it in the scene (read back and projected here by a pinhole written from the
frustum), and pixels MuJoCo itself rendered (the drone's rotors, its load, target rings,
the optimal path in the overview's background).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from quadmj import render
from quadmj.errors import InputError
from quadmj.render import camera, scene
from quadmj.render.overview import Pinhole, draw_polyline
from quadmj.twin import load_model

GL_OK, GL_REASON = render.gl_available()
requires_gl = pytest.mark.skipif(not GL_OK, reason=GL_REASON)

W, H = 320, 240
PLAIN = render.VideoOptions(width=W, height=H, fps=10.0, show_paths=False, overlay=False)
ALONE = render.VideoOptions(
    width=W, height=H, fps=10.0, show_paths=False, overlay=False, inset=False
)
ROTOR = (0.95, 0.42, 0.18)  # the MJCF's rotor material (translucent, over the sky)
LOAD = (0.16, 0.45, 0.85)  # the load's material


@pytest.fixture(scope="module")
def twin_model():
    return load_model()


def state(p, alpha=0.0, theta=0.0) -> np.ndarray:
    x = np.zeros(8)
    x[:4] = (*p, alpha, theta)
    return x


def pixels_like(img: np.ndarray, rgb, tol: int = 60) -> np.ndarray:
    """(row, column) [K, 2] of the centres of the pixels within tol of rgb (each channel):
    pixel (r, c) covers [r, r + 1) x [c, c + 1)."""
    close = np.all(np.abs(img.astype(int) - np.asarray(rgb[:3]) * 255) < tol, axis=2)
    return np.argwhere(close) + 0.5


def pinhole(glcam, points, width: int, height: int) -> np.ndarray:
    """(column, row) [K, 2] of world points through an MjvGLCamera: the test's own
    perspective projection from the camera's pos, forward, up and vertical frustum."""
    fwd, up = np.asarray(glcam.forward, float), np.asarray(glcam.up, float)
    right = np.cross(fwd, up)
    d = np.atleast_2d(points) - np.asarray(glcam.pos, float)
    depth = d @ fwd
    tan_half = glcam.frustum_top / glcam.frustum_near
    focal = 0.5 * height / tan_half  # px
    return np.column_stack(
        [width / 2 + focal * (d @ right) / depth, height / 2 - focal * (d @ up) / depth]
    )


# ----------------------------------------------------------------------------------------
# The framing (no GL)
# ----------------------------------------------------------------------------------------


def test_the_follow_view_is_the_default_and_side_stays_available(twin_model):
    assert render.VideoOptions().camera == "follow"
    assert scene.resolve_model(twin_model, "side") is twin_model
    assert scene.resolve_model(twin_model, "follow") is twin_model  # not a camera of it
    with pytest.raises(InputError, match="no camera named 'top'.*'follow' is quadmj's"):
        scene.resolve_model(twin_model, "top")


def test_follow_distance_shows_the_visible_height(twin_model):
    d = camera.follow_distance(twin_model, 0.8)
    fovy = math.radians(twin_model.vis.global_.fovy)
    assert 2 * d * math.tan(fovy / 2) == pytest.approx(0.8, rel=1e-12)


def test_follow_centres_are_exact_on_a_straight_line_and_at_rest():
    step = 0.1
    k = np.arange(200)
    drone = np.column_stack([0.01 * k, 0.5 + 0.002 * k])
    load = drone - [0.0, 0.2]
    c = camera.follow_centres(drone, load, step, half=(0.53, 0.4))
    mid = 0.5 * (drone + load)
    r = math.ceil(3 * camera.FOLLOW_SIGMA / step)
    # A symmetric kernel reproduces a linear function away from the padded ends.
    np.testing.assert_allclose(c[r:-r], mid[r:-r], atol=1e-12)
    still = camera.follow_centres(drone[:1].repeat(5, 0), load[:1].repeat(5, 0), step, half=(1, 1))
    np.testing.assert_allclose(still, mid[:1].repeat(5, 0), atol=1e-15)


def test_follow_centres_do_not_shake_with_the_swing():
    """A 1.1 Hz swing of the load moves the midpoint of drone and load by half its
    amplitude; the camera, smoothed over 0.5 s (an ideal Gaussian's gain at 1.1 Hz is
    exp(-(2 pi f sigma)^2 / 2) = 0.0025), by less than 1 % of that."""
    step, f = 1 / 30, 1.1
    t = np.arange(0, 20, step)
    drone = np.zeros((t.size, 2))
    load = np.column_stack([0.06 * np.sin(2 * np.pi * f * t), -0.2 + 0 * t])
    half = (0.53, 0.4)
    c = camera.follow_centres(drone, load, step, half=half)
    raw = camera.follow_centres(drone, load, step, half=half, sigma=0.0)  # no smoothing
    inner = slice(60, -60)  # away from the padded ends
    assert np.abs(raw[inner, 0]).max() == pytest.approx(0.03, rel=1e-3)
    assert np.abs(c[inner, 0]).max() < 0.01 * 0.03
    np.testing.assert_allclose(c[:, 1], -0.1, atol=1e-15)  # nothing moves vertically


def test_follow_centres_keep_drone_and_load_inside_the_frame():
    """A jump of 1 m is smoothed, but never so far that the drone leaves the frame."""
    step = 1 / 30
    k = np.arange(300)
    drone = np.column_stack([np.where(k < 150, 0.0, 1.0), np.zeros(300)])
    load = drone - [0.0, 0.2]
    half, margin = (0.53, 0.4), 0.08
    c = camera.follow_centres(drone, load, step, half=half, margin=margin)
    for p in (drone, load):
        assert np.all(np.abs(p - c) <= np.array(half) - margin + 1e-12)
    assert 0.0 < c[150, 0] < 1.0  # still moving smoothly


def test_draw_polyline_covers_the_segment_and_clips():
    img = np.zeros((10, 20, 3), np.uint8)
    draw_polyline(img, np.array([[2.5, 3.5], [12.5, 3.5], [40.0, 3.5]]), (255, 0, 0))
    row = img[3, :, 0]
    assert row[2:20].min() == 255 and row[:2].max() == 0  # to the edge, nothing before
    assert img[:3].max() == 0 and img[4:].max() == 0  # one pixel wide


# ----------------------------------------------------------------------------------------
# Pictures (GL)
# ----------------------------------------------------------------------------------------


def scene_camera_for(model, lookat, distance):
    """MuJoCo's own camera for a free camera at lookat/distance, azimuth 90, elevation 0."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = lookat, distance, 90.0, 0.0
    scn = mujoco.MjvScene(model, maxgeom=100)
    mujoco.mjv_updateScene(
        model, data, mujoco.MjvOption(), None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn
    )
    return mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1])


@pytest.mark.gl
@requires_gl
def test_the_drone_is_large_and_where_mujocos_camera_projects_it(twin_model):
    p = (1.0, 0.5)
    img = next(iter(render.render_frames(state(p)[None], t=np.zeros(1), options=ALONE)))
    # At rest the view centres the midpoint of drone and load, 0.1 m below the drone.
    glcam = scene_camera_for(
        twin_model, [p[0], 0.0, p[1] - 0.1], camera.follow_distance(twin_model)
    )
    assert np.allclose(glcam.pos, [p[0], -camera.follow_distance(twin_model), p[1] - 0.1])
    rotors = pixels_like(img, ROTOR)
    load = pixels_like(img, LOAD)
    # The rotor discs span 0.152 m: ~45 px at 320 x 240 (0.8 m of the plane high), ~90 px
    # at 640 x 480; the fixed side view gives them ~15 px here.
    width = rotors[:, 1].max() - rotors[:, 1].min() + 1
    expected = np.diff(
        pinhole(glcam, [[-0.076 + p[0], 0, p[1]], [0.076 + p[0], 0, p[1]]], W, H)[:, 0]
    )
    assert width == pytest.approx(expected[0], abs=3) and width > 40
    col, row = pinhole(glcam, [p[0], 0.0, p[1] + 0.0135], W, H)[0]  # the rotors' height
    assert abs(rotors[:, 1].mean() - col) < 1.5 and abs(rotors[:, 0].mean() - row) < 2
    lcol, lrow = pinhole(glcam, [p[0], 0.0, p[1] - 0.2], W, H)[0]
    assert len(load) > 30  # the load sphere: 0.032 m, ~10 px across
    assert abs(load[:, 1].mean() - lcol) < 1.5 and abs(load[:, 0].mean() - lrow) < 1.5


@pytest.mark.gl
@requires_gl
def test_the_drone_stays_large_and_inside_the_frame_during_a_transfer(twin_model):
    t = np.arange(0.0, 10.0 + 1e-9, 0.01)
    s = np.clip((t - 2.0) / 6.0, 0, 1)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5  # task 2's move: (0, 0) -> (2, 1) in 6 s
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1] = 2.0 * s, 1.0 * s
    x[:, 2] = 0.25 * np.sin(2 * np.pi * 0.9 * t) * (s > 0) * (s < 1)  # a swinging load
    opts = render.VideoOptions(
        width=W, height=H, fps=2.0, show_paths=False, overlay=False, inset=False
    )
    widths = []
    for img in render.render_frames(x, t=t, options=opts):
        rotors, load = pixels_like(img, ROTOR), pixels_like(img, LOAD)
        assert len(rotors) > 10 and len(load) > 20, "the drone or its load is not seen"
        for pts in (rotors, load):  # well inside the frame
            assert pts[:, 0].min() > 10 and pts[:, 0].max() < H - 10
            assert pts[:, 1].min() > 10 and pts[:, 1].max() < W - 10
        widths.append(rotors[:, 1].max() - rotors[:, 1].min() + 1)
    # The fixed side view, through MuJoCo's own pose of that camera: the rotor span is
    # ~19 px in the report's plane (~37 px at 640 x 480); the follow view's ~45 px.
    data = mujoco.MjData(twin_model)
    mujoco.mj_forward(twin_model, data)
    cam = mujoco.mj_name2id(twin_model, mujoco.mjtObj.mjOBJ_CAMERA, "side")
    depth = np.min(np.abs(0.0 - data.cam_xpos[cam][1]))
    side = 0.152 * 0.5 * H / math.tan(math.radians(twin_model.cam_fovy[cam]) / 2) / depth
    assert side < 20 and min(widths) > 40 and min(widths) > 2.2 * side


@pytest.mark.gl
@requires_gl
def test_rings_follow_the_moving_camera(twin_model):
    """With x_ref a fixed offset from the drone, its ring sits at that offset from the
    drone in every frame (a level camera at a fixed distance: offset * focal / distance
    pixels), and at the target's projection through that frame's MuJoCo camera."""
    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1] = 0.5 * t, 0.25 * t
    offset = np.array([0.15, 0.08])
    x_ref = x.copy()
    x_ref[:, :2] += offset
    opts = render.VideoOptions(
        width=W, height=H, fps=2.0, overlay=False, inset=False, thrust_arrows=False
    )
    panel = scene.Panel(twin_model, x, t, x_ref, None, {}, opts)
    panel.paths = panel.grid_lines = []  # the rings alone in the reference's colour
    try:
        focal = 0.5 * H / math.tan(math.radians(twin_model.vis.global_.fovy) / 2)
        d = camera.follow_distance(twin_model)
        lookats = []
        for k in range(panel.nframes):
            img = panel.frame(k)
            glcam = camera.scene_camera(panel.scene)  # MuJoCo's camera of this frame
            lookats.append(np.array(glcam.pos))
            ring = pixels_like(img, scene._RGBA_REF, tol=40)
            target = [
                *x_ref[0, :1] + 0.5 * panel.times[k],
                0.0,
                x_ref[0, 1] + 0.25 * panel.times[k],
            ]
            col, row = pinhole(glcam, target, W, H)[0]
            assert abs(ring[:, 1].mean() - col) < 1.5 and abs(ring[:, 0].mean() - row) < 1.5
            dcol, drow = pinhole(
                glcam, [x[0, 0] + 0.5 * panel.times[k], 0, 0.25 * panel.times[k]], W, H
            )[0]
            assert col - dcol == pytest.approx(offset[0] * focal / d, abs=0.5)
            assert drow - row == pytest.approx(offset[1] * focal / d, abs=0.5)
        assert np.ptp(np.array(lookats)[:, 0]) > 1.0  # the camera did move
    finally:
        panel.close()


@pytest.mark.gl
@requires_gl
def test_the_overview_trail_lies_on_the_path_mujoco_drew(twin_model):
    """The overview's background is MuJoCo's picture (the optimal path in green); the
    flown trail is drawn over it per frame through ``Pinhole``: with x_opt = x every
    trail pixel lies on that green line, and the outline surrounds the drone."""
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1] = 0.6 * t, 0.3 * t
    opts = render.VideoOptions(width=640, height=480, fps=5.0, overlay=False)
    panel = scene.Panel(twin_model, x, t, None, x, {}, opts)
    try:
        ov = panel.overview_pixels
        top = 480 - ov.bottom - ov.h
        green = pixels_like(ov.background, scene._RGBA_OPT, tol=50)
        assert len(green) > 50
        last = panel.frame(panel.nframes - 1)[top : top + ov.h, ov.left : ov.left + ov.w]
        blue = pixels_like(last, scene._RGBA_FLOWN, tol=12)  # not the load's dot
        assert len(blue) > 50
        dist = np.hypot(*(blue[:, None, :] - green[None, :, :]).transpose(2, 0, 1)).min(axis=1)
        assert np.percentile(dist, 95) <= 1.5 and dist.max() <= 2.5
        # The pinhole is MuJoCo's: Pinhole and the test's own projection agree.
        pts = np.array([[0.0, 0.0, 0.0], [1.8, 0.0, 0.9], [0.5, 0.1, -0.3]])
        r = panel.inset_rect
        np.testing.assert_allclose(
            Pinhole(ov.glcam, r.width, r.height)(pts),
            pinhole(ov.glcam, pts, r.width, r.height),
            atol=1e-9,
        )
    finally:
        panel.close()


@pytest.mark.gl
@requires_gl
@pytest.mark.parametrize(
    ("size", "verdict"),
    [
        ((640, 480), "tracked"),
        ((320, 240), "not tracked (2 of 3)"),
        ((160, 120), "tracked"),  # the text box is wider than the frame
        ((640, 480), "tracked \u00b1 1 mm"),  # not ASCII
    ],
)
def test_the_overlay_painted_by_numpy_is_the_one_mujoco_draws(twin_model, size, verdict):
    """``Overlay.composite`` (after the frame is read) against ``Overlay.draw`` (MuJoCo's
    mjr_rectangle / mjr_text in the GL pass): the same text pixels, the translucent boxes
    within 1 level of 255. A box that does not fit the frame falls back to MuJoCo's."""
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0] = 0.4 * t
    labels = {"controller": "MPC (OSQP)", "plant": "MuJoCo", "verdict": verdict}
    opts = render.VideoOptions(width=size[0], height=size[1], fps=4.0, speed=2.0)
    panel = scene.Panel(twin_model, x, t, x, x, labels, opts)
    try:
        for k in (0, panel.nframes - 1):
            panel.overlay_in_gl = True
            by_gl = panel.frame(k).astype(int)
            panel.overlay_in_gl = False
            by_numpy = panel.frame(k).astype(int)
            assert np.abs(by_gl - by_numpy).max() <= 1
            ops = panel.overlay.layout(panel._overlay_rows(k))
            text = [op for op in ops if op[0] == "text" and op[1].strip()]
            assert len(text) >= 8
        fallback = size[0] < 320 or not verdict.isascii()
        assert panel.overlay.can_composite(ops) is not fallback
        assert (panel.overlay.glyphs is None) is fallback  # painted by numpy, or not
    finally:
        panel.close()


@pytest.mark.gl
@requires_gl
def test_the_grid_is_metric_in_the_report_plane_of_the_follow_view(twin_model):
    """The grid is drawn behind the drone without parallax: its lines are where the
    report's plane has x = 0.5 m, 1.0 m and z = 0, 0.5 m, through MuJoCo's camera (with a
    camera 0.97 m away, 8 cm of depth would move them by 8 %: ~10 px here)."""
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    x = np.tile(state((0.7, 0.4)), (t.size, 1))
    opts = render.VideoOptions(width=W, height=H, fps=1.0, overlay=False, inset=False)
    panel = scene.Panel(twin_model, x, t, x, None, {}, opts)
    try:
        img = panel.frame(0)
        glcam = camera.scene_camera(panel.scene)
        grid = np.all(np.abs(img.astype(int) - np.asarray(scene._RGBA_GRID[:3]) * 255) < 12, axis=2)
        cols = np.flatnonzero(grid[5:40].mean(axis=0) > 0.8) + 0.5  # vertical lines, top rows
        rows = np.flatnonzero(grid[:, 5:60].mean(axis=1) > 0.8) + 0.5  # horizontal, left
        expect_cols = pinhole(glcam, [[0.5, 0, 0.4], [1.0, 0, 0.4]], W, H)[:, 0]
        expect_rows = pinhole(glcam, [[0.3, 0, 0.0], [0.3, 0, 0.5]], W, H)[:, 1]
        for found, expected in ((cols, expect_cols), (rows, expect_rows)):
            assert len(found) >= 2
            for e in expected:
                assert np.abs(found - e).min() <= 1.0
    finally:
        panel.close()


@pytest.mark.gl
@requires_gl
def test_a_longer_link_widens_the_follow_view():
    """A variant with a 0.8 m link: four link lengths of the plane are shown (the default
    0.8 m could not hold drone and load), so both stay well inside the frame."""
    from quadmj.variants import Mismatch, make_variant

    model = make_variant(Mismatch(link_length=4.0))
    assert camera.follow_height(0.8) == pytest.approx(3.2) and camera.follow_height(0.2) == 0.8
    big = dataclasses.replace(ALONE, width=640, height=480)
    frames = render.render_frames(
        state((1.0, 0.5), alpha=0.4)[None], t=np.zeros(1), model=model, options=big
    )
    img = next(iter(frames))
    for rgb in (ROTOR, LOAD):
        pts = pixels_like(img, rgb)
        assert len(pts) > 3
        assert pts[:, 0].min() > 48 and pts[:, 0].max() < 480 - 48


@pytest.mark.gl
@requires_gl
@pytest.mark.parametrize("camera_name", ["follow", "side"])
def test_batched_pipelined_frames_are_those_of_the_path_by_path_code(twin_model, camera_name):
    """``Panel.frames`` with ``batched_lines`` (all lines of a frame moved towards the camera
    in one pass, one loop of geoms; frame k + 1 drawn while frame k is painted) against
    ``Panel.frame(k)`` with the path-by-path code it replaces (``_add_paths``,
    ``_add_rings``), frame by frame: the same pixels, with the grid, both desired paths,
    the flown trail, the rings, the thrust arrows and the inset (the overview under the
    follow view, the close-up with its rings under a model camera), over a moving flight
    and two frames held at its end."""
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1], x[:, 2] = 0.6 * t, 0.3 * t, 0.2 * np.sin(3 * t)
    x_ref, x_opt = x.copy(), x.copy()
    x_ref[:, :2] += (0.05, 0.02)
    x_opt[:, :2] += (0.02, -0.01)
    u = np.tile([0.66, 0.05], (t.size - 1, 1))
    u[::7, 1] = 0.66  # a rotor at 0 now and then: drawn red
    labels = {"controller": "LQR", "verdict": "tracked"}
    opts = render.VideoOptions(width=W, height=H, fps=5.0, camera=camera_name)
    panels = [
        scene.Panel(twin_model, x, t, x_ref, x_opt, labels, opts, u=u, rotor_max=1.0)
        for _ in range(2)
    ]
    panels[1].batched_lines = False
    try:
        old = [panels[1].frame(k) for k in range(panels[1].nframes + 2)]  # 2 held at the end
        assert scene.Panel.batched_lines
        # frames(): the pipelined frames (frame k + 1 drawn while frame k is painted and
        # the scene of frame k + 2 is made)
        new = list(panels[0].frames(panels[0].nframes + 2))
        assert len(new) == len(old) == 13
        for a, b in zip(new, old):
            np.testing.assert_array_equal(a, b)
        assert panels[0].scene.ngeom == panels[1].scene.ngeom
    finally:
        for p in panels:
            p.close()


def test_the_floors_coarse_render_subdivision_draws_the_same_pixels(twin_model):
    """The shipped floor plane is subdivided into 1 m quads for rendering (its third size;
    72 quads instead of 28800 at 0.05 m, ~1 ms less per frame): under the model's
    directional lights the side view's frames match a 0.05 m subdivision to 1 level of 255
    on a few pixels (rounding at the quads' edges)."""
    floor = mujoco.mj_name2id(twin_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert twin_model.geom_size[floor, 2] == 1.0
    fine = load_model()
    fine.geom_size[floor, 2] = 0.05
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 8))
    x[:, 0], x[:, 1], x[:, 2] = 1.5 * t, 0.5 * t, 0.3 * np.sin(4 * t)
    opts = render.VideoOptions(width=320, height=240, fps=4.0, camera="side", overlay=False)
    coarse_frames = list(render.render_frames(x, t=t, model=twin_model, options=opts))
    fine_frames = list(render.render_frames(x, t=t, model=fine, options=opts))
    assert len(coarse_frames) == len(fine_frames) == 5
    for a, b in zip(coarse_frames, fine_frames):
        diff = np.abs(a.astype(int) - b)
        assert diff.max() <= 1
        assert (diff > 0).sum() <= 0.01 * diff[..., 0].size
        floor_rows = a[-30:, :200]  # the floor, bottom left of the side view (the inset right)
        assert floor_rows.std() > 0  # the floor's checker is drawn (not a blank frame)
