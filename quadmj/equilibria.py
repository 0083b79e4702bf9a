"""Equilibria of the analytic model (report 1.2): f(x, u) = 0.

``hover`` is the closed form (1.3)-(1.7): any (xp, yp), alpha = theta = 0, zero velocities,
Fs = (M + m) g, Fd = 0. ``find_equilibrium`` is the general solver (the report's
``dynamics_equilibrium()``): some coordinates of (x, u) are fixed, the rest are found by a
scipy least-squares root finder with the exact Jacobian. It reports failure when the
equations have no solution with those coordinates fixed. The positions (xp, yp) do not
enter f: they keep their fixed or guessed values.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from quadmj.errors import InputError
from quadmj.model import INPUT_NAMES, NX, STATE_NAMES, continuous_jacobians, dynamics
from quadmj.params import Params

__all__ = ["Equilibrium", "find_equilibrium", "hover"]

_NAMES = STATE_NAMES + INPUT_NAMES


def hover(xp: float = 0.0, yp: float = 0.0, *, params: Params | None = None):
    """The hovering equilibrium at (xp, yp): returns x_eq [8], u_eq [2]."""
    params = params or Params()
    x = np.zeros(NX)
    x[0], x[1] = float(xp), float(yp)
    if not np.all(np.isfinite(x)):
        raise InputError(f"hover position must be finite, got xp={xp!r}, yp={yp!r}")
    return x, np.array([params.hover_thrust, 0.0])


@dataclasses.dataclass(frozen=True)
class Equilibrium:
    """Result of ``find_equilibrium``.

    Attributes:
      x: state [8]; u: input [2] (the last iterate when ``success`` is False).
      success: True when max |f(x, u)| <= tol.
      residual: max |f(x, u)| at the returned point.
      message: what happened, in words.
    """

    x: np.ndarray
    u: np.ndarray
    success: bool
    residual: float
    message: str


def find_equilibrium(
    fixed: dict[str, float] | None = None,
    *,
    guess: dict[str, float] | None = None,
    params: Params | None = None,
    tol: float = 1e-10,
) -> Equilibrium:
    """Solve f(x, u) = 0 for the coordinates not in ``fixed``.

    Args:
      fixed: coordinate name -> value, names from x (xp, yp, alpha, theta, vx, vy,
        w_alpha, w_theta) and u (Fs, Fd). Default: xp = yp = 0.
      guess: starting values for free coordinates (default: the hover equilibrium).
      tol: success when max |f| <= tol.

    Example: ``find_equilibrium(guess={"alpha": 3.0})`` finds the inverted load, alpha = pi.
    """
    params = params or Params()
    fixed = {"xp": 0.0, "yp": 0.0} if fixed is None else dict(fixed)
    guess = dict(guess or {})
    for label, mapping in (("fixed", fixed), ("guess", guess)):
        unknown = sorted(set(mapping) - set(_NAMES))
        if unknown:
            raise InputError(
                f"unknown coordinate(s) {unknown} in {label}; valid names: {', '.join(_NAMES)}"
            )
        for key, value in mapping.items():
            if not np.isfinite(float(value)):
                raise InputError(f"{label}[{key!r}] must be finite, got {value!r}")
    x_h, u_h = hover(params=params)
    z0 = np.concatenate([x_h, u_h])
    for key, value in {**guess, **fixed}.items():
        z0[_NAMES.index(key)] = float(value)
    # Positions never enter f; the unknowns are the other free coordinates.
    free = [i for i, name in enumerate(_NAMES) if name not in fixed and name not in ("xp", "yp")]
    if not free:
        residual = float(np.max(np.abs(dynamics(z0[:NX], z0[NX:], params=params))))
        ok = residual <= tol
        return Equilibrium(z0[:NX], z0[NX:], ok, residual, "all coordinates fixed")

    def unpack(zf):
        z = z0.copy()
        z[free] = zf
        return z[:NX], z[NX:]

    def residual_fn(zf):
        x, u = unpack(zf)
        return dynamics(x, u, params=params)

    def jacobian_fn(zf):
        x, u = unpack(zf)
        Ac, Bc = continuous_jacobians(x, u, params=params)
        return np.hstack([Ac, Bc])[:, free]

    from scipy import optimize  # imported here: hover() alone does not need it

    sol = optimize.least_squares(
        residual_fn, z0[free], jac=jacobian_fn, method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    x, u = unpack(sol.x)
    residual = float(np.max(np.abs(residual_fn(sol.x))))
    if residual <= tol:
        return Equilibrium(x, u, True, residual, "equilibrium found")
    names = ", ".join(f"{k}={v:g}" for k, v in fixed.items())
    return Equilibrium(
        x,
        u,
        False,
        residual,
        f"no equilibrium with {names}: the closest point leaves max |f| = {residual:.3g} "
        f"(tolerance {tol:g})",
    )
