"""The two rotors: the report's inputs u = [Fs, Fd] and the rotor thrusts f = [Fl, Fr].

  Fs = Fl + Fr,  Fd = Fr - Fl   <=>   f = T u,  T = [[1/2, -1/2], [1/2, 1/2]]

A rotor pushes, it cannot pull: each thrust lies in [0, F_max] (``Params.rotor_max``).
In (Fs, Fd) these four bounds are a diamond: 0 <= Fs -+ Fd <= 2 F_max.

Two ways onto that diamond, both in rotor space (a feasible pair of rotor thrusts):

``clip_rotors``  each rotor clipped to its range: the clamp MuJoCo applies itself to a
                 ``ctrllimited`` actuator (what the plant does with any request).
``saturate``     torque first: Fd is kept (up to +-F_max), then Fs is clipped to the range
                 that Fd leaves, |Fd| <= Fs <= 2 F_max - |Fd|. Clipping each rotor alone
                 would drop the torque exactly when a large collective thrust is asked
                 (both rotors at F_max leave Fd = 0): the pitch loop loses its authority
                 when it needs it most, and a quadrotor tips over. Keeping the torque first
                 is what flight controllers' mixers do; the output is feasible, so the
                 plant applies it as it is.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ROTOR_MATRIX",
    "clip_rotors",
    "from_rotors",
    "is_saturated",
    "limit_margin",
    "saturate",
    "to_rotors",
]

#: f = T u: (Fs, Fd) -> (Fl, Fr).
ROTOR_MATRIX = np.array([[0.5, -0.5], [0.5, 0.5]])


def to_rotors(u) -> np.ndarray:
    """Rotor thrusts f = [Fl, Fr] [..., 2] N from u = [Fs, Fd] [..., 2] N."""
    u = np.asarray(u, dtype=float)
    return np.stack([0.5 * (u[..., 0] - u[..., 1]), 0.5 * (u[..., 0] + u[..., 1])], axis=-1)


def from_rotors(f) -> np.ndarray:
    """u = [Fs, Fd] [..., 2] N from rotor thrusts f = [Fl, Fr] [..., 2] N."""
    f = np.asarray(f, dtype=float)
    return np.stack([f[..., 0] + f[..., 1], f[..., 1] - f[..., 0]], axis=-1)


def clip_rotors(u, rotor_max: float | None) -> np.ndarray:
    """u [..., 2] with each rotor's thrust clipped to [0, rotor_max] (None: no limit); an
    input within the limits is returned exactly as given."""
    u = np.array(u, dtype=float)
    if rotor_max is None:
        return u
    f = to_rotors(u)
    outside = (f < 0.0) | (f > rotor_max)
    if not np.any(outside):
        return u
    clipped = from_rotors(np.clip(f, 0.0, rotor_max))
    return np.where(np.any(outside, axis=-1, keepdims=True), clipped, u)


def saturate(u, rotor_max: float | None) -> np.ndarray:
    """u [..., 2] projected onto the rotor limits torque first (see the module docstring):
    Fd clipped to [-rotor_max, rotor_max], then Fs to [|Fd|, 2 rotor_max - |Fd|]. An input
    within the limits is returned exactly as given; None: no limit."""
    u = np.array(u, dtype=float)
    if rotor_max is None:
        return u
    fd = np.clip(u[..., 1], -rotor_max, rotor_max)
    fs = np.clip(u[..., 0], np.abs(fd), 2.0 * rotor_max - np.abs(fd))
    return np.stack([fs, fd], axis=-1)


def is_saturated(u, rotor_max: float | None, *, tol: float = 1e-9) -> np.ndarray:
    """bool [..., 2]: rotor (Fl, Fr) at (or beyond) 0 or rotor_max, within tol N."""
    f = to_rotors(u)
    if rotor_max is None:
        return np.zeros(f.shape, dtype=bool)
    return (f <= tol) | (f >= rotor_max - tol)


def limit_margin(u, rotor_max: float, *, margin: float = 0.1) -> dict:
    """How a trajectory's inputs u [N, 2] sit within the rotor limits [0, rotor_max].

    Returns {rotor_max, min_thrust, max_thrust [N], margin (the smallest distance to a
    limit as a share of rotor_max; negative when violated), required (``margin``),
    within (margin >= required), message}.
    """
    f = to_rotors(u)
    lo, hi = float(np.min(f)), float(np.max(f))
    slack = min(lo, rotor_max - hi) / rotor_max
    within = bool(slack >= margin)
    if within:
        message = (
            f"rotor thrusts {lo:.3f}..{hi:.3f} N lie within [0, {rotor_max:.3f}] N with a "
            f"margin of {100 * slack:.0f} %"
        )
    elif slack >= 0:
        message = (
            f"rotor thrusts {lo:.3f}..{hi:.3f} N come within {100 * slack:.1f} % of the limits "
            f"[0, {rotor_max:.3f}] N (less than the {100 * margin:.0f} % margin)"
        )
    else:
        message = (
            f"rotor thrusts {lo:.3f}..{hi:.3f} N violate the limits [0, {rotor_max:.3f}] N: "
            "the optimum is not flyable by these rotors"
        )
    return {
        "rotor_max": float(rotor_max),
        "min_thrust": lo,
        "max_thrust": hi,
        "margin": float(slack),
        "required": float(margin),
        "within": within,
        "message": message,
    }
