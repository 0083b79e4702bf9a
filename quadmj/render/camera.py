"""The cameras a flight is filmed with: the model's own, or the ``follow`` view.

``follow`` (the default main view) is not a camera of the model: it is MuJoCo's free camera
(``mjCAMERA_FREE``) looking along +y (azimuth 90 deg, elevation 0) at the report's plane,
at the distance that shows ``follow_height(L)`` metres of that plane from the bottom of
the frame to the top (the model's ``visual/global/fovy``): ``FOLLOW_HEIGHT``, or four link
lengths L for a longer link (a variant). Per frame its look-at point is the
midpoint of the drone and the load, smoothed over the frames by a Gaussian of
``FOLLOW_SIGMA`` seconds of flight (centred: the whole flight is known, so the camera
neither lags nor shakes with the swing), then moved the least so that both stay at least
``FOLLOW_MARGIN`` of the visible height inside the frame.

Everything drawn into a frame is placed with the pose MuJoCo itself uses for it:
``scene_camera`` reads the camera ``mjv_updateScene`` / ``mjv_updateCamera`` put in the
scene, so overlays stay where the picture is, for fixed and moving cameras alike.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "FOLLOW",
    "FOLLOW_HEIGHT",
    "FOLLOW_LINKS",
    "FOLLOW_MARGIN",
    "FOLLOW_SIGMA",
    "follow_centres",
    "follow_distance",
    "follow_height",
    "scene_camera",
]

FOLLOW = "follow"  # the name of the follow view in ``VideoOptions.camera``
FOLLOW_HEIGHT = 0.8  # m of the report's plane from the frame's bottom to its top
FOLLOW_SIGMA = 0.5  # s, the smoothing of the look-at point
FOLLOW_MARGIN = 0.1  # of the visible height, kept between drone or load and the frame edge
FOLLOW_LINKS = 4.0  # a longer link: the visible height in link lengths


def follow_height(link: float) -> float:
    """Visible height [m] of the follow view for a link of length link [m]."""
    return max(FOLLOW_HEIGHT, FOLLOW_LINKS * link)


def follow_distance(model, visible_height: float = FOLLOW_HEIGHT) -> float:
    """Distance [m] from which the free camera of ``model`` (vertical field of view
    ``model.vis.global_.fovy`` [deg]) shows visible_height [m] at its look-at point."""
    half = math.radians(float(model.vis.global_.fovy)) / 2
    return 0.5 * visible_height / math.tan(half)


def follow_centres(
    drone: np.ndarray,
    load: np.ndarray,
    step: float,
    *,
    half: tuple[float, float],
    sigma: float = FOLLOW_SIGMA,
    margin: float = FOLLOW_MARGIN * FOLLOW_HEIGHT,
) -> np.ndarray:
    """Look-at points (x, z) [K, 2] [m] of the follow view for drone and load positions
    (x, z) [K, 2] at K frames step [s] of flight apart.

    The midpoint of drone and load convolved with a Gaussian of sigma [s] (the ends padded
    with their first and last value), then clipped per axis so that drone and load lie at
    least margin [m] inside the visible half-extents half = (half width, half height) [m]
    (when both cannot, the centre of the two).
    """
    mid = 0.5 * (drone + load)
    smooth = mid.copy()
    if mid.shape[0] > 1 and step > 0 and sigma > 0:
        r = min(math.ceil(3 * sigma / step), mid.shape[0])
        j = np.arange(-r, r + 1)
        kernel = np.exp(-0.5 * (j * step / sigma) ** 2)
        kernel /= kernel.sum()
        padded = np.pad(mid, ((r, r), (0, 0)), mode="edge")
        for axis in range(2):
            smooth[:, axis] = np.convolve(padded[:, axis], kernel, mode="valid")
    room = np.maximum(np.asarray(half, float) - margin, 0.0)
    lo = np.maximum(drone, load) - room
    hi = np.minimum(drone, load) + room
    return np.where(lo <= hi, np.clip(smooth, lo, hi), mid)


def scene_camera(scene):
    """MuJoCo's camera of a scene after ``mjv_updateScene`` / ``mjv_updateCamera``: the
    ``MjvGLCamera`` (pos [3], forward [3], up [3], frustum) of the picture, the mean of the
    two stereo eyes (the same camera twice without stereo)."""
    import mujoco

    return mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])


def camera_axes(glcam) -> np.ndarray:
    """[3, 3] rotation whose columns are the camera's right, up and back axes (world):
    right = forward x up, in float math (the products and differences ``np.cross`` makes,
    without its cost on 3-vectors, ~80 us)."""
    f0, f1, f2 = (float(v) for v in glcam.forward)
    u0, u1, u2 = (float(v) for v in glcam.up)
    right = (f1 * u2 - f2 * u1, f2 * u0 - f0 * u2, f0 * u1 - f1 * u0)
    return np.array([[right[0], u0, -f0], [right[1], u1, -f1], [right[2], u2, -f2]])


def half_height(glcam, depth: float) -> float:
    """Half the visible height [m] at depth [m] along the camera's forward axis."""
    if glcam.orthographic:
        return float(glcam.frustum_top)
    return depth * float(glcam.frustum_top) / float(glcam.frustum_near)
