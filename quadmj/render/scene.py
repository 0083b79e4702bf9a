"""One panel of a video: the MuJoCo scene of a flight at each frame time, with its paths.

Notation (see ``quadmj.model``): x = [xp, yp, alpha, theta, vx, vy, w_alpha, w_theta] [8];
a flight is X: [N, 8] at sample times t: [N] (s, strictly increasing). The report's plane is
MuJoCo's x-z plane: the drone sits at world (xp, y0, yp) and the load at
(xp + L sin(alpha), y0, yp - L cos(alpha)), with y0 and L read from the model.

A frame is the view of ``VideoOptions.camera`` (the follow view of ``quadmj.render.camera``
or a camera of the model) with the paths, drawn by MuJoCo; under a camera of the model the
close-up inset (``VideoOptions.inset``: the drone and load from the model's ``track``
camera in a bordered rectangle at the bottom) in the same GL pass. Then, into the frame
read back, the overlay (``quadmj.render.overlay``) and, under the follow view, the
overview inset (``quadmj.render.overview``). Whatever is drawn in the scene is placed
with MuJoCo's camera of that picture (``camera.scene_camera``). ``Panel.frames`` makes the
frames in order, pipelined: frame k + 1 is drawn by the GL while frame k is painted.
With the applied inputs u and the rotor limit, a rotor whose thrust
(Fl, Fr) = ((Fs - Fd) / 2, (Fs + Fd) / 2) is within 1e-6 N of 0 or of the limit (or beyond)
is drawn red in that frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from quadmj.errors import InputError
from quadmj.render.backend import Canvas
from quadmj.render.camera import (
    FOLLOW,
    FOLLOW_MARGIN,
    camera_axes,
    follow_centres,
    follow_distance,
    follow_height,
    half_height,
    scene_camera,
)
from quadmj.render.options import VideoOptions, frame_times
from quadmj.render.overlay import Overlay, inset_rect
from quadmj.render.overview import Overview

if TYPE_CHECKING:
    import mujoco

__all__ = ["Panel", "resolve_model"]

# Okabe-Ito-like colours that stand out on the sky and the grey floor (RGBA, float32).
_RGBA_REF = np.array([0.80, 0.18, 0.52, 1.0], np.float32)  # reference: magenta
_RGBA_OPT = np.array([0.00, 0.62, 0.45, 1.0], np.float32)  # optimal: bluish green
_RGBA_FLOWN = np.array([0.10, 0.35, 0.75, 1.0], np.float32)  # flown trail: blue
_RGBA_LINK = np.array([0.25, 0.25, 0.28, 1.0], np.float32)
_LOAD_FADE = 0.45  # load paths: the drone path's colour mixed with white, and thinner
_BACKDROP_RGB = np.array([0.78, 0.86, 0.945])  # the shipped skybox's colour in the side view
_RGBA_BORDER = (0.10, 0.12, 0.16, 1.0)  # the inset's frame: the overlay boxes' colour, opaque
_RGBA_SATURATED = np.array([0.90, 0.10, 0.10, 1.0], np.float32)  # a rotor at 0 or its limit
_RGBA_THRUST = np.array([0.95, 0.60, 0.10, 1.0], np.float32)  # thrust arrows: orange
_RGBA_GRID = np.array([0.66, 0.73, 0.82, 1.0], np.float32)  # the metric grid, faint
_RGBA_MARK = np.array([0.20, 0.20, 0.25, 1.0], np.float32)  # start and goal crosses
_GRID_STEP = 0.5  # m
_ARROW_PER_N = 0.36  # m of arrow per N of thrust (hover, 0.33 N per rotor: 0.12 m)
_ARROW_WIDTH = 0.004  # m
_RGBA_LOAD = np.array([0.16, 0.45, 0.85, 1.0], np.float32)  # the load in the overview
_RGBA_VIEW = np.array([0.10, 0.12, 0.16, 1.0], np.float32)  # the follow view's outline
_INSET_CAMERA = "track"  # the close-up under a model's camera
_OVERVIEW_CAMERA = "side"  # the overview under the follow view
_ZERO3, _EYE9 = np.zeros(3), np.eye(3).ravel()


def _circle(n: int) -> np.ndarray:
    """A closed n-gon of radius 1 in the x-z plane, [n + 1, 3]."""
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([np.cos(a), np.zeros_like(a), np.sin(a)])


_CIRCLE = _circle(16)  # target rings in the frame (~11 px radius at 640 x 480)
# In the close-up (~21 px): within 0.7 px of a circle; every segment is a draw call.
_CIRCLE_INSET = _circle(12)


def _lighter(rgba: np.ndarray, fade: float) -> np.ndarray:
    """rgba mixed with white by fade (opaque: transparency would need a sorted scene)."""
    out = rgba.copy()
    out[:3] = rgba[:3] + fade * (1.0 - rgba[:3])
    return out


def _interp(t: np.ndarray, x: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """States [K, 8] at times tq [K], linear between samples (t [N], x [N, 8])."""
    if x.shape[0] == 1:
        return np.repeat(x, tq.size, axis=0)
    return np.column_stack([np.interp(tq, t, x[:, j]) for j in range(x.shape[1])])


def _simplify(points: np.ndarray, tol: float, max_points: int) -> np.ndarray:
    """Indices of a polyline [P, 3] kept by Ramer-Douglas-Peucker with tolerance tol [m]."""
    n = points.shape[0]
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, bool)
    keep[[0, n - 1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        seg = b - a
        rel = points[i + 1 : j] - a
        den = float(seg @ seg)
        if den > 0:
            s = np.clip(rel @ seg / den, 0.0, 1.0)
            d = np.linalg.norm(rel - s[:, None] * seg, axis=1)
        else:
            d = np.linalg.norm(rel, axis=1)
        k = int(np.argmax(d))
        if d[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    idx = np.flatnonzero(keep)
    if idx.size > max_points:  # noisy data: thin out evenly, keeping both ends
        idx = idx[np.unique(np.linspace(0, idx.size - 1, max_points).round().astype(int))]
    return idx


SATURATION_TOL = 1e-6  # N: a rotor thrust this close to 0 or to the limit is saturated


def _saturation(t, u, rotor_max, times) -> np.ndarray | None:
    """[frames, 2] bool: rotor (left, right) saturated at each frame time (the input held
    from its sample time to the next); None without u or rotor_max."""
    if u is None or rotor_max is None:
        return None
    f = np.column_stack([(u[:, 0] - u[:, 1]) / 2, (u[:, 0] + u[:, 1]) / 2])  # (Fl, Fr)
    sat = (f <= SATURATION_TOL) | (f >= rotor_max - SATURATION_TOL)
    k = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(u) - 1)
    return sat[k]


def _thrusts(t, u, times) -> np.ndarray | None:
    """[frames, 2] rotor thrusts (Fl, Fr) [N] held from each input's sample time; None
    without u."""
    if u is None:
        return None
    f = np.column_stack([(u[:, 0] - u[:, 1]) / 2, (u[:, 0] + u[:, 1]) / 2])
    return f[np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(u) - 1)]


def _rotor_geoms(model, twin) -> dict[int, int]:
    """{geom id: 0 (left) or 1 (right)}: per actuator, the geom named like its site, else
    the drone's geom nearest to that site (the rotor disc)."""
    import mujoco

    out = {}
    for side, act in enumerate(twin.ctrl_ids):
        site = int(model.actuator_trnid[act, 0])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, site) or ""
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name) if name else -1
        if gid < 0:
            body = model.site_bodyid[site]
            cand = np.flatnonzero(model.geom_bodyid == body)
            if cand.size == 0:
                continue
            d = np.linalg.norm(model.geom_pos[cand] - model.site_pos[site], axis=1)
            gid = int(cand[np.argmin(d)])
        out[int(gid)] = side
    return out


@dataclasses.dataclass
class _Path:
    points: np.ndarray  # [P, 3] world, in the report's plane
    rgba: np.ndarray  # [4] float32
    width: float  # px
    dist: float  # m, moved this far towards the camera along the rays (negative: away)
    times: np.ndarray | None = None  # [P] for the flown trail, drawn up to the current time


@dataclasses.dataclass
class _Lines:
    """Polylines joined for one pass: points [Q, 3] (world), dist [Q, 1] (each point's
    path's), start [S] (segment i joins points start[i] and start[i] + 1), width [S] px
    and rgba (S arrays [4] float32), in the order the paths were given."""

    points: np.ndarray
    dist: np.ndarray
    start: np.ndarray
    width: np.ndarray
    rgba: list

    @classmethod
    def of(cls, paths: list[_Path]) -> _Lines:
        pts = [p.points for p in paths]
        sizes = [len(q) for q in pts]
        offsets = np.cumsum([0, *sizes])
        start = [offsets[i] + np.arange(n - 1) for i, n in enumerate(sizes) if n > 1]
        nseg = [max(n - 1, 0) for n in sizes]
        return cls(
            np.concatenate(pts) if pts else np.zeros((0, 3)),
            np.concatenate([np.full(n, p.dist) for n, p in zip(sizes, paths)] or [np.zeros(0)])[
                :, None
            ],
            np.concatenate(start).astype(int) if start else np.zeros(0, int),
            np.concatenate([np.full(n, p.width) for n, p in zip(nseg, paths)] or [np.zeros(0)]),
            [p.rgba for n, p in zip(nseg, paths) for _ in range(n)],
        )


class Panel:
    """Renders one flight with one model; frames at times t[0] + k / fps, held at the end."""

    _PATH_TOL = 2.5e-3  # m, polyline simplification tolerance (~0.6 px at 640 px)
    _MAX_PATH_POINTS = 300
    # Everything drawn lies in the report's plane and is then moved, per frame, this far
    # [m] towards the camera along its rays (negative: away), which keeps its pixels (no
    # parallax, with any camera) and sets what covers what: the flown trail in front of
    # the optimal path in front of the reference; the link line and the target rings in
    # front of the drone's geoms, the grid behind them.
    _Y_REF, _Y_OPT, _Y_FLOWN = -0.006, -0.003, 0.002
    _LINK_Y = 0.004
    _RING_Y = 0.03
    # In the close-up the rings go behind the load's plane instead (the drone occludes them
    # and stays readable: it is large there), and the link line just in front of it.
    _INSET_RING_Y = -0.03
    _INSET_LINK_Y = 0.002
    _GRID_Y = -0.08  # the grid: just behind the drone's plane
    _BACKDROP_EMISSION = 20.0  # makes the backdrop's colour ~95 % emission, ~5 % lighting
    # The text boxes painted by MuJoCo in the GL pass (True) or, the same pixels, by numpy
    # into the frame read back (``Overlay.composite``, ~2 ms faster per frame).
    overlay_in_gl = False
    # The lines of a frame (grid, paths, rings) moved towards the camera in one numpy pass
    # and put in the scene in one loop (True), or path by path as ``_add_paths`` and
    # ``_add_rings`` do (False): the same geoms, ~1.5 ms slower per frame.
    batched_lines = True

    def __init__(
        self, model, x, t, x_ref, x_opt, labels, options: VideoOptions, u=None, rotor_max=None
    ) -> None:
        import mujoco

        from quadmj.twin import TwinMap

        self.mj = mujoco
        self.model = model
        self.options = options
        self.follow = options.camera == FOLLOW
        cam_obj = mujoco.mjtObj.mjOBJ_CAMERA
        self.cam = -1 if self.follow else mujoco.mj_name2id(model, cam_obj, options.camera)
        self.twin = TwinMap(model)
        self.data = mujoco.MjData(model)
        self.x, self.t, self.x_ref, self.x_opt = x, t, x_ref, x_opt
        self.labels = labels
        self.times = frame_times(t, options.fps, speed=options.speed, window=options.window)
        self.xs = _interp(t, x, self.times)
        self.xs_ref = _interp(t, x_ref, self.times) if x_ref is not None else None
        self.xs_opt = _interp(t, x_opt, self.times) if x_opt is not None else None
        target = self.xs_opt if self.xs_opt is not None else self.xs_ref
        self.error = None if target is None else np.hypot(*(self.xs[:, :2] - target[:, :2]).T)
        self.error_name = "opt" if self.xs_opt is not None else "ref"
        self.saturated = _saturation(t, u, rotor_max, self.times)  # [frames, 2] or None
        self.thrust = _thrusts(t, u, self.times) if options.thrust_arrows else None
        self.rotor_geoms = _rotor_geoms(model, self.twin) if self.saturated is not None else ()
        self.rotor_sites = [int(model.actuator_trnid[a, 0]) for a in self.twin.ctrl_ids]

        # Geometry of the report's plane in this model, at qpos0.
        mujoco.mj_kinematics(model, self.data)
        anchor = self.data.xanchor[self.twin.joint_ids[2]]
        self.link = float(np.linalg.norm(self.data.xipos[self.twin.load_body] - anchor))
        self.y0 = float(self.data.xpos[self.twin.drone_body][1])
        self.anchor_offset = anchor - self.data.xpos[self.twin.drone_body]

        self.line_w = max(1.0, round(5.0 * options.width / 640.0) / 2)  # 2.5 px at 640
        self.paths = self._build_paths() if options.show_paths else []
        self.grid_lines = self._build_grid() if options.show_paths and options.grid else []
        # What ``_add_lines`` draws per frame: the target rings' centres (world [frames,
        # 3]); the grid and desired paths joined once (``_joined_lines``).
        self._joined: tuple | None = None
        self.drone_at = self._world(self.xs, False)
        rings = ((self.xs_ref, _RGBA_REF, 0.045), (self.xs_opt, _RGBA_OPT, 0.03))
        self.rings = [(self._world(xs, False), c, r) for xs, c, r in rings if xs is not None]

        self.camera = self._main_camera()
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0  # the rotor sites are for actuators, not for show
        n_user = sum(p.points.shape[0] for p in self.paths) + 2 * _CIRCLE.shape[0] + 8
        n_user += len(self.grid_lines) + 8  # the grid and markers, arrows, the outline
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + n_user + 100)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = options.skybox
        self._set_costly_flags(options.shadows, options.reflection)
        self.canvas = Canvas(model, options.width, options.height, samples=options.antialias)
        try:
            self.backdrop_rgba = None if options.skybox else self._calibrate_backdrop()
            self.overlay = Overlay(self.canvas, self._legend_entries() if options.overlay else [])
            self._setup_inset()
        except BaseException:
            self.canvas.close()
            raise

    # -- construction ---------------------------------------------------------------------
    def _set_costly_flags(self, shadows: bool, reflection: bool) -> None:
        """Shadows and reflections: each one more pass over the scene."""
        flags = self.scene.flags
        flags[self.mj.mjtRndFlag.mjRND_SHADOW] = shadows
        flags[self.mj.mjtRndFlag.mjRND_REFLECTION] = reflection

    def _main_camera(self):
        """The MjvCamera of the main view: the model's camera, or the follow view (its
        look-at points per frame in ``self.lookat`` [frames, 3])."""
        mujoco, camera = self.mj, self.mj.MjvCamera()
        if not self.follow:
            camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            camera.fixedcamid = self.cam
            return camera
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.azimuth, camera.elevation = 90.0, 0.0  # along +y, level
        height = follow_height(self.link)
        camera.distance = follow_distance(self.model, height)
        opts = self.options
        half = (0.5 * height * opts.width / opts.height, 0.5 * height)
        drone, load = (self._world(self.xs, load)[:, [0, 2]] for load in (False, True))
        margin = FOLLOW_MARGIN * height
        centres = follow_centres(drone, load, opts.speed / opts.fps, half=half, margin=margin)
        self.lookat = np.column_stack(
            [centres[:, 0], np.full(len(centres), self.y0), centres[:, 1]]
        )
        camera.lookat[:] = self.lookat[0]
        return camera

    def _setup_inset(self) -> None:
        """The inset's camera and rectangle (``self.inset_cam`` = -1: no inset): under the
        follow view an overview of the whole flight from the model's ``side`` camera
        (``self.overview``), else a close-up from its ``track`` camera."""
        mujoco, options = self.mj, self.options
        self.inset_cam = -1
        self.overview = self.follow
        name = _OVERVIEW_CAMERA if self.overview else _INSET_CAMERA
        if not options.inset or options.camera == name:
            return
        self.inset_cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if self.inset_cam < 0:  # a model without the camera: no inset (documented)
            return
        self.inset_camera = mujoco.MjvCamera()
        self.inset_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.inset_camera.fixedcamid = self.inset_cam
        rect = inset_rect(
            options.width,
            options.height,
            scale=options.inset_scale,
            pad=self.overlay.pad,
            legend_width=self.overlay.legend_width(),
        )
        if rect is None:  # a frame too narrow for it: no inset
            self.inset_cam = -1
            return
        *box, self.inset_border = rect
        self.inset_rect = mujoco.MjrRect(*box)  # border included
        if self.overview:
            self.overview_pixels = self._build_overview()
            return
        # The link rod: capsules and cylinders of the load body thinner than L / 20, drawn
        # as the link line instead (see _render_inset).
        model = self.model
        rods = (model.geom_bodyid == self.twin.load_body) & np.isin(
            model.geom_type, [mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER]
        )
        self.inset_rods = {
            int(i) for i in np.flatnonzero(rods & (model.geom_size[:, 0] < self.link / 20))
        }

    def _world(self, xs: np.ndarray, load: bool) -> np.ndarray:
        """World points [K, 3] of the drone (or the load) for states xs [K, 8]."""
        px, pz = xs[:, 0], xs[:, 1]
        if load:
            px = px + self.anchor_offset[0] + self.link * np.sin(xs[:, 2])
            pz = pz + self.anchor_offset[2] - self.link * np.cos(xs[:, 2])
        return np.column_stack([px, np.full_like(px, self.y0), pz])

    def _polyline(self, xs, load: bool, dist: float, rgba, width: float, times=None) -> _Path:
        pts = self._world(xs, load)
        idx = _simplify(pts, self._PATH_TOL, self._MAX_PATH_POINTS)
        return _Path(
            np.ascontiguousarray(pts[idx]),
            np.asarray(rgba, np.float32),
            width,
            dist,
            None if times is None else times[idx],
        )

    def _build_paths(self) -> list[_Path]:
        paths = []
        thin = max(1.0, self.line_w - 1.0)
        for xs, rgba, dist in (
            (self.x_ref, _RGBA_REF, self._Y_REF),
            (self.x_opt, _RGBA_OPT, self._Y_OPT),
        ):
            if xs is not None:
                paths.append(self._polyline(xs, True, dist, _lighter(rgba, _LOAD_FADE), thin))
                paths.append(self._polyline(xs, False, dist, rgba, self.line_w))
        flown = self._polyline(self.x, False, self._Y_FLOWN, _RGBA_FLOWN, thin, times=self.t)
        paths.append(flown)
        return paths

    def _build_grid(self) -> list[_Path]:
        """Two-point paths: a _GRID_STEP grid over the flight's extent (+- one step), just
        behind the drone's plane, and crosses at the desired path's ends."""
        xs = [a for a in (self.x, self.x_ref, self.x_opt) if a is not None]
        pts = np.concatenate([self._world(a, load) for a in xs for load in (False, True)])
        lo = np.floor(pts.min(axis=0) / _GRID_STEP - 1) * _GRID_STEP
        hi = np.ceil(pts.max(axis=0) / _GRID_STEP + 1) * _GRID_STEP
        y, dist = self.y0, self._GRID_Y
        lines = []
        for gx in np.arange(lo[0], hi[0] + 1e-9, _GRID_STEP):
            seg = np.array([[gx, y, lo[2]], [gx, y, hi[2]]])
            lines.append(_Path(seg, _RGBA_GRID, 1.0, dist))
        for gz in np.arange(lo[2], hi[2] + 1e-9, _GRID_STEP):
            seg = np.array([[lo[0], y, gz], [hi[0], y, gz]])
            lines.append(_Path(seg, _RGBA_GRID, 1.0, dist))
        ends = self.x_ref if self.x_ref is not None else self.x_opt
        if ends is not None:
            for p in self._world(ends[[0, -1]], False):
                for d in (np.array([1.0, 0, 1.0]), np.array([1.0, 0, -1.0])):
                    seg = np.stack([p - 0.03 * d, p + 0.03 * d])
                    lines.append(_Path(seg, _RGBA_MARK, self.line_w, self._Y_REF))
        return lines

    def _add_thrust(self, k: int, dist: float) -> None:
        """An arrow per rotor from its site along the drone's z axis, length = thrust."""
        if self.thrust is None:
            return
        data = self.data
        up = data.xmat[self.twin.drone_body].reshape(3, 3)[:, 2]
        for side, site in enumerate(self.rotor_sites):
            a = data.site_xpos[site]
            b = a + _ARROW_PER_N * self.thrust[k, side] * up
            if np.linalg.norm(b - a) < 1e-4:
                continue
            sat = self.saturated is not None and self.saturated[k, side]
            a2, b2 = self._toward_camera(np.stack([a, b]), dist)
            g = self._add_geom(
                self.mj.mjtGeom.mjGEOM_ARROW,
                _RGBA_SATURATED if sat else _RGBA_THRUST,
                _ZERO3,
                _ZERO3,
            )
            if g is not None:
                self.mj.mjv_connector(g, self.mj.mjtGeom.mjGEOM_ARROW, _ARROW_WIDTH, a2, b2)

    def _legend_entries(self) -> list[tuple[str, np.ndarray]]:
        if not self.options.show_paths:
            return []
        entries = []
        if self.x_ref is not None:
            entries.append(("reference", _RGBA_REF))
        if self.x_opt is not None:
            entries.append(("optimal", _RGBA_OPT))
        entries.append(("flown", _RGBA_FLOWN))
        return entries

    def _calibrate_backdrop(self) -> np.ndarray:
        """rgba [4] that makes the backdrop render as _BACKDROP_RGB under this model's lights.

        Rendered colour = (emission + lighting) * rgba; one frame of the backdrop alone
        measures that gain.
        """
        mujoco = self.mj
        probe = 0.03
        mujoco.mj_forward(self.model, self.data)
        self._update_scene(self.camera, mujoco.mjtCatBit.mjCAT_ALL)
        self.scene.ngeom = 0
        self._add_backdrop(np.array([probe, probe, probe, 1.0], np.float32))
        self.canvas.render(self.scene)
        centre = self.canvas.read()[self.options.height // 2, self.options.width // 2]
        gain = centre.astype(float) / 255.0 / probe
        if not np.all((gain > 1.0) & (centre < 250)):  # unexpected lighting: assume none
            gain = np.full(3, self._BACKDROP_EMISSION)
        rgba = np.ones(4, np.float32)
        rgba[:3] = np.clip(_BACKDROP_RGB / gain, 0.0, 1.0)
        return rgba

    def _update_scene(self, camera, categories) -> None:
        """The model's geoms at ``self.data`` seen from ``camera`` into ``self.scene``, and
        that camera as MuJoCo made it (``self.glcam``, ``self.eye`` [3])."""
        self.mj.mjv_updateScene(
            self.model, self.data, self.option, None, camera, categories, self.scene
        )
        self._read_camera()

    def _read_camera(self) -> None:
        self.glcam = scene_camera(self.scene)
        self.eye = np.array(self.glcam.pos, float)

    # -- per frame --------------------------------------------------------------------------
    @property
    def nframes(self) -> int:
        return self.times.size

    def frame(self, k: int) -> np.ndarray:
        """Frame [H, W, 3] uint8 number k (k past the end holds the last frame's state)."""
        return self._paint(*self._read(self._submit(self._prepare(min(k, self.nframes - 1)))))

    def frames(self, count: int | None = None) -> Iterator[np.ndarray]:
        """Frames 0 .. count - 1 (default ``nframes``; past the end the last one held), the
        pixels of ``frame(k)``, pipelined: while the GL's threads draw frame k + 1, Python
        paints frame k's overlay and overview, the caller takes it, and the scene of frame
        k + 2 is made, so that only the GL submission itself waits for the GL."""
        count = self.nframes if count is None else count
        if count <= 0:
            return
        last = self.nframes - 1
        pending = self._submit(self._prepare(0))
        ahead = self._prepare(min(1, last)) if count > 1 else None
        for k in range(count):
            read = self._read(pending)
            if ahead is not None:
                pending, ahead = self._submit(ahead), None
            yield self._paint(*read)
            if k + 2 < count:
                ahead = self._prepare(min(k + 2, last))

    def _prepare(self, k: int) -> tuple:
        """Frame k's scene (``self.scene``: the model at frame k's state, the paths, the
        link, the arrows, the backdrop) and what frame k needs of that state later (the
        overlay's layout, the overview's lines), without the GL; returns what ``_submit``
        needs. The state is frame k's until the next ``_prepare``."""
        mujoco = self.mj
        self.twin.set_state(self.data, self.xs[k])
        mujoco.mj_forward(self.model, self.data)
        if self.follow:
            self.camera.lookat[:] = self.lookat[k]
        self._update_scene(self.camera, mujoco.mjtCatBit.mjCAT_ALL)
        self._mark_rotors(k)
        self._add_link(self._LINK_Y)
        if self.options.show_paths:
            if self.batched_lines:
                self._add_lines(k, *self._joined_lines(), self._RING_Y, _CIRCLE)
            else:
                if self.options.grid:
                    self._add_paths(k, self.grid_lines)
                self._add_paths(k, self.paths)
                self._add_rings(k, self._RING_Y, _CIRCLE)
        self._add_thrust(k, self._LINK_Y)
        if self.backdrop_rgba is not None:  # last: the depth test skips what covers it
            self._add_backdrop(self.backdrop_rgba)
        rows = ops = None
        in_gl = self.overlay_in_gl
        if self.options.overlay:
            rows = self._overlay_rows(k)
            ops = self.overlay.layout(rows)
            in_gl = in_gl or not self.overlay.can_composite(ops)
        lines = self._overview_lines() if self.inset_cam >= 0 and self.overview else None
        return k, rows, ops, in_gl, lines

    def _submit(self, prepared: tuple) -> tuple:
        """Frame k of a ``_prepare`` (the state must still be frame k's) asked of the GL:
        the scene, the close-up inset, the overlay when in GL; started (``Canvas.flush``)
        without waiting. Returns what ``_read`` needs."""
        k, rows, ops, in_gl, lines = prepared
        self.canvas.render(self.scene)
        if self.inset_cam >= 0 and not self.overview:
            self._render_inset(k)
        if ops is not None and in_gl:
            self.overlay.draw(rows, ops)
        self.canvas.flush()
        return k, ops, in_gl, lines

    def _read(self, pending: tuple) -> tuple:
        """The pixels of a ``_submit`` (waiting for the GL) and what ``_paint`` needs."""
        k, ops, in_gl, lines = pending
        image = self.canvas.read()
        composite = ops is not None and not in_gl
        if composite:
            self.overlay.make_glyphs()  # in the GL: before the next frame is submitted
        return image, k, ops if composite else None, lines

    def _paint(self, image: np.ndarray, k: int, ops, lines) -> np.ndarray:
        """The overlay (ops: its layout, when painted by numpy) and the overview (lines:
        its ``_overview_lines``) into frame k's image; returns image."""
        if ops is not None:
            self.overlay.composite(image, ops)
        if lines is not None:
            self.overview_pixels.draw(image, k, lines)
        return image

    def _overlay_rows(self, k: int) -> list[tuple[str, str]]:
        rows = [("time", f"{self.times[k]:.2f} s")]
        rows += list(self.labels.items())
        if self.error is not None:
            rows.append((f"error vs {self.error_name}", f"{1e3 * self.error[k]:.1f} mm"))
        if self.options.speed != 1.0:
            rows.append(("speed", f"{self.options.speed:g}x"))
        return rows

    def _mark_rotors(self, k: int) -> None:
        """Rotors whose thrust is at 0 or at the limit in frame k drawn in red."""
        if self.saturated is None:
            return
        mujoco, scene = self.mj, self.scene
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self.rotor_geoms:
                if self.saturated[k, self.rotor_geoms[g.objid]]:
                    g.rgba[:] = _RGBA_SATURATED

    def _build_overview(self) -> Overview:
        """The overview's background, rendered once: the world's static geoms, the sky,
        the grid, the desired paths and their crosses, from the inset camera."""
        mujoco = self.mj
        self.twin.set_state(self.data, self.xs[0])
        mujoco.mj_forward(self.model, self.data)
        self._update_scene(self.inset_camera, mujoco.mjtCatBit.mjCAT_STATIC)
        if self.backdrop_rgba is not None:
            self._add_backdrop(self.backdrop_rgba, self.inset_rect)
        if self.options.show_paths:
            if self.options.grid:
                self._add_paths(0, self.grid_lines, width=1.0)
            self._add_paths(0, [p for p in self.paths if p.times is None], width=1.5)
        self._render_in_rect()
        r = self.inset_rect
        buf = np.empty((r.height, r.width, 3), np.uint8)
        mujoco.mjr_readPixels(buf, None, r, self.canvas.con)
        flown = self._world(self.xs, False)
        before = self._world(self.x[self.t < self.times[0]], False)
        width = 2 if self.options.show_paths else 0
        return Overview(
            self.glcam,
            (r.left, r.bottom, r.width, r.height),
            self.inset_border,
            np.ascontiguousarray(buf[::-1]),
            flown,
            _RGBA_FLOWN,
            width,
            before=before if width else None,
        )

    def _overview_lines(self) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """The drone now (its arm, link and load) and the outline of the main view, in the
        report's plane, for the overview: [(points [P, 3], rgba, width px)]."""
        data, twin = self.data, self.twin
        arm = data.site_xpos[self.rotor_sites]
        link = np.stack([data.xanchor[twin.joint_ids[2]], data.xipos[twin.load_body]])
        h = half_height(self.glcam, self.camera.distance)
        w = h * self.options.width / self.options.height
        axes = camera_axes(self.glcam)
        right, up = axes[:, 0], axes[:, 1]
        centre = np.array(self.camera.lookat)
        corners = [(-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)]
        box = np.array([centre + sx * w * right + sy * h * up for sx, sy in corners])
        return [
            (box, _RGBA_VIEW, 1),
            (link, _RGBA_LINK, 1),
            (arm, _RGBA_LINK, 2),
            (link[1:], _RGBA_LOAD, 3),
        ]

    def _render_in_rect(self) -> None:
        """The scene into the inset rectangle with its border, without shadows or
        reflections (each another pass over the scene)."""
        mujoco, scene = self.mj, self.scene
        self._set_costly_flags(False, False)
        scene.framewidth = self.inset_border
        scene.framergb[:] = _RGBA_BORDER[:3]
        mujoco.mjr_render(self.inset_rect, scene, self.canvas.con)
        scene.framewidth = 0
        self._set_costly_flags(self.options.shadows, self.options.reflection)

    def _render_inset(self, k: int) -> None:
        """The close-up: the scene from the inset camera in its rectangle, framed by MuJoCo.

        Only the moving bodies are shown, not the world's static geoms: the floor, metres
        behind the drone, would read as ground right under the load. Of the paths only the
        target rings are drawn, behind the drone. On a software rasterizer the cost is in
        the vertices of the tessellated geoms, not in the few pixels, so the pass is kept
        lean: no shadows or reflections (each another pass over the scene), translucent
        geoms (the rotors) drawn opaque (MuJoCo draws translucent ones twice, sorted), and
        the link rod's capsule left to the link line, which is drawn anyway. About half the
        cost of the plain second pass: ~1 ms per frame at 640 x 480.
        """
        mujoco, scene = self.mj, self.scene
        self._update_scene(
            self.inset_camera, mujoco.mjtCatBit.mjCAT_DYNAMIC | mujoco.mjtCatBit.mjCAT_DECOR
        )
        self._mark_rotors(k)
        for i in range(scene.ngeom):  # the model's geoms: a handful
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self.inset_rods:
                g.type = mujoco.mjtGeom.mjGEOM_NONE  # drawn as nothing
            elif g.rgba[3] < 1.0:
                g.rgba[3] = 1.0
        if self.backdrop_rgba is not None:
            self._add_backdrop(self.backdrop_rgba, self.inset_rect)
        self._add_link(self._INSET_LINK_Y)
        self._add_thrust(k, self._INSET_LINK_Y)
        if self.options.show_paths:
            if self.batched_lines:
                self._add_lines(k, None, None, self._INSET_RING_Y, _CIRCLE_INSET)
            else:
                self._add_rings(k, self._INSET_RING_Y, _CIRCLE_INSET)
        self._render_in_rect()

    def _add_geom(self, kind, rgba, size, pos, mat=None):
        """Append a user geom to the scene; None when the scene is full."""
        scene = self.scene
        if scene.ngeom >= scene.maxgeom:
            return None
        g = scene.geoms[scene.ngeom]
        self.mj.mjv_initGeom(g, kind, size, pos, _EYE9 if mat is None else mat, rgba)
        scene.ngeom += 1
        return g

    def _add_line(self, rgba, width: float, a, b) -> None:
        g = self._add_geom(self.mj.mjtGeom.mjGEOM_LINE, rgba, _ZERO3, _ZERO3)
        if g is not None:
            self.mj.mjv_connector(g, self.mj.mjtGeom.mjGEOM_LINE, width, a, b)

    def _add_backdrop(self, rgba, rect=None) -> None:
        """A plate facing the scene's camera just inside the far plane, in the sky's
        colour, filling a viewport rect (default: the frame).

        It stands in for the skybox, which costs more than the rest of the frame on a
        software rasterizer; it follows the camera, so it works with moving cameras too.
        """
        g = self._add_geom(self.mj.mjtGeom.mjGEOM_BOX, rgba, _ZERO3, _ZERO3)
        if g is not None:
            self._place_backdrop(g, self.canvas.rect if rect is None else rect)
            g.emission = self._BACKDROP_EMISSION
            g.specular = g.shininess = g.reflectance = 0.0
            g.castshadow = 0

    def _place_backdrop(self, g, rect) -> None:
        """Move the backdrop geom g in front of the scene's camera, to fill rect."""
        model = self.model
        depth = 0.9 * model.vis.map.zfar * model.stat.extent
        axes = camera_axes(self.glcam)
        half_h = half_height(self.glcam, depth)
        half_w = half_h * rect.width / rect.height
        g.size[:] = (1.1 * half_w, 1.1 * half_h, 1e-3 * depth)
        g.pos[:] = self.eye + depth * np.asarray(self.glcam.forward)
        g.mat[:] = axes.reshape(g.mat.shape)

    def _add_link(self, dist: float) -> None:
        """Draw the link as a line dist [m] towards the camera: its capsule (~1 px wide)
        breaks up without antialiasing."""
        data = self.data
        a, b = self._toward_camera(
            np.stack([data.xanchor[self.twin.joint_ids[2]], data.xipos[self.twin.load_body]]),
            dist,
        )
        self._add_line(_RGBA_LINK, max(1.5, 0.6 * self.line_w), a, b)

    def _add_paths(self, k: int, paths: list[_Path], width: float | None = None) -> None:
        """Paths as seen at frame k, each moved its dist towards the camera (width [px]:
        instead of their own); the flown trail up to the current time and then to the
        drone."""
        for path in paths:
            pts = path.points
            if path.times is not None:  # the flown trail, up to the current time
                j = int(np.searchsorted(path.times, self.times[k], side="right"))
                if j == 0:
                    continue
                pts = np.concatenate([pts[:j], self._world(self.xs[k : k + 1], False)])
            pts = self._toward_camera(pts, path.dist)
            w = path.width if width is None else min(width, path.width)
            for i in range(pts.shape[0] - 1):
                self._add_line(path.rgba, w, pts[i], pts[i + 1])

    def _add_rings(self, k: int, dist: float, circle: np.ndarray) -> None:
        """Target rings (polygons circle [P, 3] of radius 1) at frame k, moved dist [m]
        towards the camera (in front of the drone in the main view, so they stay visible
        when it is on target)."""
        for xs, rgba, radius in ((self.xs_ref, _RGBA_REF, 0.045), (self.xs_opt, _RGBA_OPT, 0.03)):
            if xs is not None:
                centre = self._world(xs[k : k + 1], False)[0]
                ring = self._toward_camera(centre + radius * circle, dist)
                for i in range(ring.shape[0] - 1):
                    self._add_line(rgba, self.line_w, ring[i], ring[i + 1])

    def _joined_lines(self) -> tuple[_Lines, _Path | None]:
        """The grid and the desired paths as one ``_Lines`` (made again when
        ``grid_lines`` or ``paths`` is replaced), and the flown trail (the last path)."""
        grid, paths = self.grid_lines, self.paths
        if self._joined is None or self._joined[0] is not grid or self._joined[1] is not paths:
            static = [p for p in grid + paths if p.times is None]
            trail = next((p for p in paths if p.times is not None), None)
            self._joined = (grid, paths, _Lines.of(static), trail)
        return self._joined[2], self._joined[3]

    def _add_lines(self, k: int, lines, trail, ring_dist: float, circle: np.ndarray) -> None:
        """The lines of frame k as ``_add_paths`` (lines: a ``_Lines`` or None, then the
        flown trail: a ``_Path`` or None) and ``_add_rings`` (ring_dist, circle) add them,
        in the same order and with the same numbers: every point moved towards the camera
        in one pass, then one geom per segment."""
        pts, dist, start, width, rgba = [], [], [], [], []
        n = 0
        if lines is not None and lines.start.size:
            pts, dist, start = [lines.points], [lines.dist], [lines.start]
            width, rgba = [lines.width], list(lines.rgba)
            n = lines.points.shape[0]
        if trail is not None:  # up to the current time, then to the drone
            j = int(np.searchsorted(trail.times, self.times[k], side="right"))
            if j:
                pts += [trail.points[:j], self.drone_at[k : k + 1]]
                dist.append(np.full((j + 1, 1), trail.dist))
                start.append(n + np.arange(j))
                width.append(np.full(j, trail.width))
                rgba += [trail.rgba] * j
                n += j + 1
        m = circle.shape[0]
        for centres, colour, radius in self.rings:
            pts.append(centres[k] + radius * circle)
            dist.append(np.full((m, 1), ring_dist))
            start.append(n + np.arange(m - 1))
            width.append(np.full(m - 1, self.line_w))
            rgba += [colour] * (m - 1)
            n += m
        if not rgba:
            return
        moved = self._toward_camera(np.concatenate(pts), np.concatenate(dist))
        start = np.concatenate(start)
        a, b, w = moved[start], moved[start + 1], np.concatenate(width).tolist()
        mujoco, scene = self.mj, self.scene
        init, connect, line = mujoco.mjv_initGeom, mujoco.mjv_connector, mujoco.mjtGeom.mjGEOM_LINE
        geoms, first = scene.geoms, scene.ngeom
        count = min(len(rgba), scene.maxgeom - first)  # a full scene: the rest left out
        for i in range(count):
            g = geoms[first + i]
            init(g, line, _ZERO3, _ZERO3, _EYE9, rgba[i])
            connect(g, line, w[i], a[i], b[i])
        scene.ngeom = first + count

    def _toward_camera(self, points: np.ndarray, dist) -> np.ndarray:
        """Points [..., 3] moved dist [m] (a number, or one per point [..., 1]) towards the
        scene's camera along their rays (same pixels)."""
        ray = points - self.eye
        depth = np.linalg.norm(ray, axis=-1, keepdims=True)
        return self.eye + ray * (1.0 - dist / depth)

    def close(self) -> None:
        self.canvas.close()


def resolve_model(model, camera: str, where: str = "") -> mujoco.MjModel:
    """The model to film (default: the shipped twin), checked to have the camera."""
    import mujoco

    from quadmj.twin import TwinMap, load_model

    pre = f"{where}: " if where else ""
    if model is None:
        model = load_model()
    elif not isinstance(model, mujoco.MjModel):
        raise InputError(f"{pre}model must be a mujoco.MjModel or None, got {type(model).__name__}")
    TwinMap(model)  # the joints and actuators quadmj needs, named in the error if missing
    if camera != FOLLOW and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or f"#{i}"
            for i in range(model.ncam)
        ]
        raise InputError(
            f"{pre}VideoOptions.camera: the model has no camera named {camera!r} "
            f"(it has: {', '.join(names) or 'none'}); {FOLLOW!r} is quadmj's following view"
        )
    return model
