"""Reference curves between equilibria (report chapter 2).

``ref_curve`` is the general quintic (report 2.1): on [t0, tf] it meets a position,
velocity and acceleration at both ends,

  y(t) = k0 + k1 s + k2 s^2 + k3 s^3 + k4 s^4 + k5 s^5,   s = t - t0,  T = tf - t0,
  k0 = y0, k1 = v0, k2 = a0 / 2,
  b1 = (yf - y0) - (k2 T^2 + v0 T),  b2 = vf - (a0 T + v0),  b3 = af - a0,
  k3 = (b3 T^2 - 8 b2 T + 20 b1) / (2 T^3)
  k4 = (-b3 T^2 + 7 b2 T - 15 b1) / T^4
  k5 = (b3 T^2 - 6 b2 T + 12 b1) / (2 T^5)            (2.1)

With zero velocities and accelerations it is y0 + (yf - y0)(10 r^3 - 15 r^4 + 6 r^5),
r = s / T. Outside [t0, tf] the curve holds its end values.

The task references (all 8 states and both inputs) are sampled on t_k = k dt, k = 0..TT-1,
and cut into thirds of n1 = n2 = TT // 3 samples (the last third takes the rest):

  step     eq0 for the first TT // 2 samples, eq1 after
  smooth   eq0 | poly5 eq0 -> eq1 | eq1
  doubles  eq0 | poly5 eq0 -> eq1 | poly5 eq1 -> eq0   (the report's double S)

A poly5 piece of n samples is evaluated at r = k / n, k = 0..n-1, as in the report (so
it stops one sample short of its target). Two velocity modes:

  "report"      the velocity references are interpolated like every other coordinate,
                so between hovering equilibria they are zero even while moving (the
                report's choice, and what its optimal costs refer to);
  "consistent"  vx, vy, w_alpha, w_theta are the time derivatives of the xp, yp, alpha,
                theta references (kinematically consistent).

Input references are interpolated the same way (the hover input throughout between two
hovers). Sample convention: x_ref [TT, 8] for states x_0..x_{TT-1}, u_ref [TT-1, 2] for
inputs u_0..u_{TT-2}.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from quadmj.errors import InputError
from quadmj.model import NU, NX, as_float_array, check_dt

__all__ = [
    "REFERENCE_KINDS",
    "VELOCITY_MODES",
    "Reference",
    "build_reference",
    "poly5_coefficients",
    "ref_curve",
]

REFERENCE_KINDS = ("step", "smooth", "doubles")
VELOCITY_MODES = ("report", "consistent")
_POS = slice(0, 4)  # xp, yp, alpha, theta
_VEL = slice(4, 8)  # their rates


def poly5_coefficients(T: float, y0, v0, a0, yf, vf, af) -> np.ndarray:
    """Coefficients k0..k5 [6, ...] of the quintic (2.1) on an interval of length T > 0."""
    if not np.isfinite(T) or T <= 0:
        raise InputError(f"ref_curve needs tf > t0, got an interval of {T!r} s")
    y0, v0, a0, yf, vf, af = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (y0, v0, a0, yf, vf, af))
    )
    k2 = 0.5 * a0
    b1 = (yf - y0) - (k2 * T**2 + v0 * T)
    b2 = vf - (a0 * T + v0)
    b3 = af - a0
    k3 = (b3 * T**2 - 8 * b2 * T + 20 * b1) / (2 * T**3)
    k4 = (-b3 * T**2 + 7 * b2 * T - 15 * b1) / T**4
    k5 = (b3 * T**2 - 6 * b2 * T + 12 * b1) / (2 * T**5)
    return np.stack([y0, v0, k2, k3, k4, k5])


def ref_curve(t, t0: float, y0, tf: float, yf, *, v0=0.0, a0=0.0, vf=0.0, af=0.0):
    """The quintic (2.1) and its derivatives at times t.

    Args:
      t: times [N] (s). t0, tf: start and end of the transition (s), tf > t0.
      y0, yf: end values, scalars or arrays [d] (one curve per component).
      v0, a0, vf, af: end velocities and accelerations (default 0), broadcast like y0.
    Returns:
      (y, dy, ddy), each [N] or [N, d]; held constant (zero rates) outside [t0, tf].
    """
    t = np.asarray(t, dtype=float)
    k = poly5_coefficients(float(tf) - float(t0), y0, v0, a0, yf, vf, af)
    T = float(tf) - float(t0)
    s = np.clip(t - t0, 0.0, T).reshape(t.shape + (1,) * (k.ndim - 1))
    y = sum(k[i][None] * s**i for i in range(6))
    dy = sum(i * k[i][None] * s ** (i - 1) for i in range(1, 6))
    ddy = sum(i * (i - 1) * k[i][None] * s ** (i - 2) for i in range(2, 6))
    outside = ((t < t0) | (t > tf)).reshape(s.shape)
    dy = np.where(outside, 0.0, dy)
    ddy = np.where(outside, 0.0, ddy)
    # hold the end values exactly (the polynomial reproduces them only to rounding)
    y = np.where((t >= tf).reshape(s.shape), np.asarray(yf, dtype=float), y)
    y = np.where((t <= t0).reshape(s.shape), np.asarray(y0, dtype=float), y)
    return y, dy, ddy


@dataclasses.dataclass(frozen=True)
class Reference:
    """A sampled reference. t: [TT] (s), x: [TT, 8], u: [TT-1, 2]."""

    kind: str
    velocity: str
    dt: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray

    @property
    def TT(self) -> int:
        return len(self.t)


def _segment(k: np.ndarray, start: int, n: int, y0: np.ndarray, y1: np.ndarray, dt: float):
    """Samples k of a poly5 piece from y0 to y1 that starts at sample ``start`` and spans n
    samples (r = (k - start) / n); returns (y, dy/dt) [len(k), d]."""
    r = (k - start) / n
    y, dy, _ = ref_curve(r, 0.0, y0, 1.0, y1)
    return y, dy / (n * dt)


def build_reference(
    kind: str,
    x_eq0,
    u_eq0,
    x_eq1,
    u_eq1,
    *,
    TT: int,
    dt: float,
    velocity: str = "report",
) -> Reference:
    """The ``kind`` reference (step, smooth, doubles) from (x_eq0, u_eq0) to (x_eq1, u_eq1).

    x_eq*: [8], u_eq*: [2] (any states and inputs, usually two equilibria); TT samples at
    dt seconds. See the module docstring for the construction and the velocity modes.
    """
    if kind not in REFERENCE_KINDS:
        raise InputError(f"unknown reference {kind!r}; valid: {', '.join(REFERENCE_KINDS)}")
    if velocity not in VELOCITY_MODES:
        raise InputError(f"unknown velocity mode {velocity!r}; valid: {', '.join(VELOCITY_MODES)}")
    dt = check_dt(dt)
    if isinstance(TT, bool) or not isinstance(TT, (int, np.integer)) or TT < 6:
        raise InputError(f"TT must be an integer number of samples >= 6, got {TT!r}")
    z0 = np.concatenate(
        [
            as_float_array(x_eq0, "x_eq0", (NX,), "state"),
            as_float_array(u_eq0, "u_eq0", (NU,), "input"),
        ]
    )
    z1 = np.concatenate(
        [
            as_float_array(x_eq1, "x_eq1", (NX,), "state"),
            as_float_array(u_eq1, "u_eq1", (NU,), "input"),
        ]
    )
    if z0.shape != (NX + NU,) or z1.shape != (NX + NU,):
        raise InputError("x_eq* must be [8] and u_eq* [2] (one state and one input each)")
    k = np.arange(TT)
    z = np.empty((TT, NX + NU))
    dz = np.zeros((TT, NX + NU))
    if kind == "step":
        half = TT // 2
        z[:half], z[half:] = z0, z1
    else:
        n1 = n2 = TT // 3
        n3 = TT - n1 - n2
        z[:n1] = z0
        mid = slice(n1, n1 + n2)
        z[mid], dz[mid] = _segment(k[mid], n1, n2, z0, z1, dt)
        last = slice(n1 + n2, TT)
        if kind == "smooth":
            z[last] = z1
        else:
            z[last], dz[last] = _segment(k[last], n1 + n2, n3, z1, z0, dt)
    x, u = z[:, :NX], z[:-1, NX:]
    if velocity == "consistent":
        x = x.copy()
        x[:, _VEL] = dz[:, _POS]
    return Reference(kind=kind, velocity=velocity, dt=dt, t=k * dt, x=x, u=u)
