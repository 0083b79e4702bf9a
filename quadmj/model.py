"""The report's analytic model: continuous dynamics, explicit Euler, exact derivatives.

Notation (report, Introduction), used throughout quadmj:

  x = [xp, yp, alpha, theta, vx, vy, w_alpha, w_theta]   state [8]
      (m, m, rad, rad, m/s, m/s, rad/s, rad/s); (xp, yp) is the drone's centre of mass,
      alpha the link angle from the downward vertical (absolute), theta the drone's roll.
  u = [Fs, Fd] = [Fl + Fr, Fr - Fl]                       input [2] (N)
  p = Params (Table 1): M, m, J, g, L, l

Continuous dynamics f(x, u) = dx/dt (the Introduction's equations, which are right):

  (M+m) dvx = m L w_alpha^2 sin(alpha) - Fs (sin(theta) - m/M sin(alpha-theta) cos(alpha))
  (M+m) dvy = -m L w_alpha^2 cos(alpha) + Fs (cos(theta) + m/M sin(alpha-theta) sin(alpha))
              - (M+m) g
  M L dw_alpha = -Fs sin(alpha - theta)
  J dw_theta = l Fd

Discrete dynamics (report (1.1), with its two typos corrected: explicit Euler of the above):

  x[t+1] = F(x[t], u[t]) = x[t] + dt f(x[t], u[t])
  A = dF/dx = I + dt df/dx   [8, 8]        B = dF/du = dt df/du   [8, 2]

With rho = m/M and phi = 2 alpha - theta the thrust directions simplify to
  sin(theta) - rho sin(alpha-theta) cos(alpha) = (1 + rho/2) sin(theta) - rho/2 sin(phi)
  cos(theta) + rho sin(alpha-theta) sin(alpha) = (1 + rho/2) cos(theta) - rho/2 cos(phi)
which is the form the derivative code below uses.

Every public function accepts one state ``x: [8]`` with ``u: [2]`` or a trajectory
``X: [T, 8]`` with ``U: [T, 2]`` (any leading shape, the same for both), in float64.
The compiled kernels (numba, cached on disk) are the single implementation; the public
functions validate their input and call them.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from quadmj.checks import (
    INPUT_NAMES,
    INPUT_UNITS,
    NU,
    NX,
    STATE_NAMES,
    STATE_UNITS,
    check_dt,
)
from quadmj.checks import float_array as as_float_array
from quadmj.errors import InputError
from quadmj.params import Params

__all__ = [
    "INPUT_NAMES",
    "INPUT_UNITS",
    "NU",
    "NX",
    "STATE_NAMES",
    "STATE_UNITS",
    "as_float_array",
    "check_dt",
    "continuous_jacobians",
    "dynamics",
    "dynamics_hessian",
    "jacobians",
    "rollout",
    "step",
]

# NX, NU, the names and units, as_float_array and check_dt live in quadmj.checks (numpy
# only) and are re-exported here.
_DEFAULT_PARAMS = Params()

# Where the Euler step's Jacobians can be nonzero: A - I = dt df/dx and B = dt df/du, as
# (row, column) pairs (the kinematic rows, then the vx, vy and w_alpha rows; B: Fs drives
# vx, vy, w_alpha, Fd drives w_theta). ``continuous_jacobians_into`` writes no other entry.
JACOBIAN_NONZEROS = (
    (
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
        (4, 2),
        (4, 3),
        (4, 6),
        (5, 2),
        (5, 3),
        (5, 6),
        (6, 2),
        (6, 3),
    ),
    ((4, 0), (5, 0), (6, 0), (7, 1)),
)

_jit = numba.njit(cache=True, nogil=True)
# The kernels every Newton iteration calls have explicit signatures: they load from numba's
# on-disk cache when this module is imported (with numba's one-time set-up), so the first
# solve in a process runs at the speed of the others. The rest compile or load on first use.
_jit_sig = functools.partial(numba.njit, cache=True, nogil=True)
# The per-step model functions are inlined into every compiled loop that calls them
# (numba compiles each function on its own: a call per step through arrays or returned
# tuples costs more than the arithmetic).
_inline = numba.njit(inline="always")

# ----------------------------------------------------------------------------------------
# Compiled kernels. p = [M, m, J, g, L, l] (Params.as_array()).
# ----------------------------------------------------------------------------------------


@_inline
def _angles(alpha, theta):
    """sin and cos of alpha, theta, phi = 2 alpha - theta and alpha - theta, from four
    trigonometric calls (angle-sum identities; exact at alpha = theta = 0)."""
    sa, ca = np.sin(alpha), np.cos(alpha)
    st, ct = np.sin(theta), np.cos(theta)
    s2a, c2a = 2.0 * sa * ca, ca * ca - sa * sa
    sp, cp = s2a * ct - c2a * st, c2a * ct + s2a * st
    sat, cat = sa * ct - ca * st, ca * ct + sa * st
    return sa, ca, st, ct, sp, cp, sat, cat


@_inline
def f_values(x0, x1, x2, x3, x4, x5, x6, x7, Fs, Fd, p):
    """f(x, u), the continuous-time derivative, as an 8-tuple from the state's and the
    input's entries: scalars only, so the compiled loops keep them in registers (~7x
    faster than through arrays); ``f_into`` is the array form."""
    M, m, J, g, L, l = p[0], p[1], p[2], p[3], p[4], p[5]
    rho = m / M
    sa, ca, st, ct, sp, cp, sat, _ = _angles(x2, x3)
    # Written so that hover (theta = phi = 0, Fs = (M+m) g) gives exactly zero.
    g4 = st + 0.5 * rho * (st - sp)
    g5 = ct + 0.5 * rho * (ct - cp)
    mLw2 = m * L * x6 * x6
    S = M + m
    return (
        x4,
        x5,
        x6,
        x7,
        (mLw2 * sa - Fs * g4) / S,
        (-mLw2 * ca + Fs * g5 - S * g) / S,
        -Fs * sat / (M * L),
        l * Fd / J,
    )


@_inline
def step_values(x0, x1, x2, x3, x4, x5, x6, x7, Fs, Fd, p, dt):
    """x + dt f(x, u), the explicit-Euler step, as an 8-tuple (see ``f_values``)."""
    f = f_values(x0, x1, x2, x3, x4, x5, x6, x7, Fs, Fd, p)
    return (
        x0 + dt * f[0],
        x1 + dt * f[1],
        x2 + dt * f[2],
        x3 + dt * f[3],
        x4 + dt * f[4],
        x5 + dt * f[5],
        x6 + dt * f[6],
        x7 + dt * f[7],
    )


@_inline
def put_row(X, t, v):
    """X[t, :8] = the 8-tuple v (inlined into the compiled callers, as ``step_row``)."""
    X[t, 0], X[t, 1], X[t, 2], X[t, 3] = v[0], v[1], v[2], v[3]
    X[t, 4], X[t, 5], X[t, 6], X[t, 7] = v[4], v[5], v[6], v[7]


@_inline
def step_row(X, t, U, s, p, dt):
    """The Euler step from the state X[t] with the input U[s], as an 8-tuple."""
    return step_values(
        X[t, 0], X[t, 1], X[t, 2], X[t, 3], X[t, 4], X[t, 5], X[t, 6], X[t, 7],
        U[s, 0], U[s, 1], p, dt,
    )  # fmt: skip


@_jit
def f_into(x, u, p, out):
    """out[8] = f(x, u), the continuous-time derivative."""
    f = f_values(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], u[0], u[1], p)
    for i in range(8):
        out[i] = f[i]


@_jit
def step_into(x, u, p, dt, out):
    """out[8] = x + dt f(x, u), the explicit-Euler step (out may alias x)."""
    y = step_values(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], u[0], u[1], p, dt)
    for i in range(8):
        out[i] = y[i]


@_inline
def jacobian_values(x0, x1, x2, x3, x4, x5, x6, x7, Fs, Fd, p):
    """The nonzeros of df/dx (a 12-tuple) and df/du (a 4-tuple) in the order of
    ``JACOBIAN_NONZEROS``; every other entry is exactly zero (see ``f_values``)."""
    M, m, J, L, l = p[0], p[1], p[2], p[4], p[5]
    rho = m / M
    k = 1.0 + 0.5 * rho
    sa, ca, st, ct, sp, cp, sat, cat = _angles(x2, x3)
    S = M + m
    mL = m * L
    w = x6
    g4 = k * st - 0.5 * rho * sp
    g5 = k * ct - 0.5 * rho * cp
    dv = (
        1.0,  # d xp' / d vx, and so on for yp, alpha, theta
        1.0,
        1.0,
        1.0,
        # vx row: (mL w^2 sin(alpha) - Fs g4) / S
        (mL * w * w * ca + Fs * rho * cp) / S,
        -Fs * (k * ct + 0.5 * rho * cp) / S,
        2.0 * mL * w * sa / S,
        # vy row: (-mL w^2 cos(alpha) + Fs g5) / S - g
        (mL * w * w * sa + Fs * rho * sp) / S,
        -Fs * (k * st + 0.5 * rho * sp) / S,
        -2.0 * mL * w * ca / S,
        # w_alpha row: -Fs sin(alpha - theta) / (M L)
        -Fs * cat / (M * L),
        Fs * cat / (M * L),
    )
    # B: Fs drives vx, vy, w_alpha; Fd drives w_theta (l Fd / J)
    return dv, (-g4 / S, g5 / S, -sat / (M * L), l / J)


@_jit
def continuous_jacobians_into(x, u, p, Ac, Bc):
    """Ac[8, 8] = df/dx, Bc[8, 2] = df/du (every entry written)."""
    dv, bv = jacobian_values(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], u[0], u[1], p)
    for i in range(8):
        for j in range(8):
            Ac[i, j] = 0.0
        Bc[i, 0] = 0.0
        Bc[i, 1] = 0.0
    Ac[0, 4], Ac[1, 5], Ac[2, 6], Ac[3, 7] = dv[0], dv[1], dv[2], dv[3]
    Ac[4, 2], Ac[4, 3], Ac[4, 6] = dv[4], dv[5], dv[6]
    Ac[5, 2], Ac[5, 3], Ac[5, 6] = dv[7], dv[8], dv[9]
    Ac[6, 2], Ac[6, 3] = dv[10], dv[11]
    Bc[4, 0], Bc[5, 0], Bc[6, 0], Bc[7, 1] = bv[0], bv[1], bv[2], bv[3]


@_jit
def jacobians_into(x, u, p, dt, A, B):
    """A[8, 8] = I + dt df/dx, B[8, 2] = dt df/du."""
    continuous_jacobians_into(x, u, p, A, B)
    for i in range(8):
        for j in range(8):
            A[i, j] *= dt
        A[i, i] += 1.0
        B[i, 0] *= dt
        B[i, 1] *= dt


@_jit
def hessian_contract_into(x, u, p, lam, H):
    """H[10, 10] = sum_i lam[i] d^2 f_i / dz^2 with z = [x, u] (continuous f).

    Only the vx, vy and w_alpha rows of f are nonlinear; their second derivatives
    involve alpha (z2), theta (z3), w_alpha (z6) and Fs (z8).
    """
    M, m, L = p[0], p[1], p[4]
    alpha, theta, w = x[2], x[3], x[6]
    Fs = u[0]
    rho = m / M
    k = 1.0 + 0.5 * rho
    sa, ca, st, ct, sp, cp, sat, cat = _angles(alpha, theta)
    S = M + m
    mL = m * L
    l4 = lam[4] / S
    l5 = lam[5] / S
    l6 = lam[6] / (M * L)
    for i in range(10):
        for j in range(10):
            H[i, j] = 0.0
    # d2/dalpha2
    H[2, 2] = (
        l4 * (-mL * w * w * sa - Fs * 2.0 * rho * sp)
        + l5 * (mL * w * w * ca + Fs * 2.0 * rho * cp)
        + l6 * (Fs * sat)
    )
    # d2/dalpha dtheta
    H[2, 3] = l4 * (Fs * rho * sp) + l5 * (-Fs * rho * cp) + l6 * (-Fs * sat)
    # d2/dtheta2
    H[3, 3] = (
        l4 * (-Fs * (-k * st + 0.5 * rho * sp))
        + l5 * (Fs * (-k * ct + 0.5 * rho * cp))
        + l6 * (Fs * sat)
    )
    # d2/dalpha dw, d2/dw2
    H[2, 6] = l4 * (2.0 * mL * w * ca) + l5 * (2.0 * mL * w * sa)
    H[6, 6] = l4 * (2.0 * mL * sa) + l5 * (-2.0 * mL * ca)
    # d2/d(alpha, theta) dFs
    H[2, 8] = l4 * (rho * cp) + l5 * (rho * sp) + l6 * (-cat)
    H[3, 8] = l4 * (-(k * ct + 0.5 * rho * cp)) + l5 * (-(k * st + 0.5 * rho * sp)) + l6 * cat
    for i, j in ((2, 3), (2, 6), (2, 8), (3, 8)):
        H[j, i] = H[i, j]


@_jit
def _dynamics_batch(X, U, p, out):
    for t in range(X.shape[0]):
        f_into(X[t], U[t], p, out[t])


@_jit
def _continuous_jacobians_batch(X, U, p, Ac, Bc):
    for t in range(X.shape[0]):
        continuous_jacobians_into(X[t], U[t], p, Ac[t], Bc[t])


@_jit_sig("void(f8[:, ::1], f8[:, ::1], f8[::1], f8, f8[:, :, ::1], f8[:, :, ::1])")
def jacobians_batch(X, U, p, dt, A, B):
    """A[t], B[t] along a trajectory; X: [T, 8] (or longer), U: [T, 2]."""
    for t in range(U.shape[0]):
        jacobians_into(X[t], U[t], p, dt, A[t], B[t])


@_jit
def _hessian_batch(X, U, p, lam, H):
    for t in range(X.shape[0]):
        hessian_contract_into(X[t], U[t], p, lam[t], H[t])


@_jit_sig("void(f8[:], f8[:, :], f8[::1], f8, f8[:, ::1])")
def rollout_into(x0, U, p, dt, X):
    """Open-loop explicit-Euler rollout: X[0] = x0, X[t+1] = F(X[t], U[t]); X: [T+1, 8]."""
    for i in range(8):
        X[0, i] = x0[i]
    for t in range(U.shape[0]):
        put_row(X, t + 1, step_row(X, t, U, t, p, dt))


# ----------------------------------------------------------------------------------------
# Validated public API.
# ----------------------------------------------------------------------------------------


def _states_inputs(x, u) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    x = as_float_array(x, "x", (NX,), "state [xp, yp, alpha, theta, vx, vy, w_alpha, w_theta]")
    u = as_float_array(u, "u", (NU,), "input [Fs, Fd]")
    lead = x.shape[:-1]
    if u.shape[:-1] != lead:
        raise InputError(
            f"x and u must have the same leading shape, got x {x.shape} and u {u.shape}"
        )
    return x.reshape(-1, NX), u.reshape(-1, NU), lead


def _param_array(params: Params | None) -> np.ndarray:
    if params is None:
        params = _DEFAULT_PARAMS
    if not isinstance(params, Params):
        raise TypeError(f"params must be a quadmj.Params, got {type(params).__name__}")
    return params.as_array()


def dynamics(x, u, *, params: Params | None = None) -> np.ndarray:
    """Continuous-time derivative f(x, u); x: [..., 8], u: [..., 2] -> [..., 8]."""
    X, U, lead = _states_inputs(x, u)
    out = np.empty_like(X)
    _dynamics_batch(X, U, _param_array(params), out)
    return out.reshape(*lead, NX)


def step(x, u, *, dt: float, params: Params | None = None) -> np.ndarray:
    """Explicit-Euler step x + dt f(x, u); x: [..., 8], u: [..., 2] -> [..., 8]."""
    dt = check_dt(dt)
    X, U, lead = _states_inputs(x, u)
    out = np.empty_like(X)
    _dynamics_batch(X, U, _param_array(params), out)
    return (X + dt * out).reshape(*lead, NX)


def continuous_jacobians(x, u, *, params: Params | None = None) -> tuple[np.ndarray, np.ndarray]:
    """df/dx: [..., 8, 8] and df/du: [..., 8, 2] at (x, u)."""
    X, U, lead = _states_inputs(x, u)
    n = X.shape[0]
    Ac = np.empty((n, NX, NX))
    Bc = np.empty((n, NX, NU))
    _continuous_jacobians_batch(X, U, _param_array(params), Ac, Bc)
    return Ac.reshape(*lead, NX, NX), Bc.reshape(*lead, NX, NU)


def jacobians(x, u, *, dt: float, params: Params | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact Jacobians of the Euler step: A = I + dt df/dx [..., 8, 8], B = dt df/du [..., 8, 2]."""
    dt = check_dt(dt)
    X, U, lead = _states_inputs(x, u)
    n = X.shape[0]
    A = np.empty((n, NX, NX))
    B = np.empty((n, NX, NU))
    jacobians_batch(X, U, _param_array(params), dt, A, B)
    return A.reshape(*lead, NX, NX), B.reshape(*lead, NX, NU)


def dynamics_hessian(x, u, lam, *, params: Params | None = None) -> np.ndarray:
    """sum_i lam_i d^2 f_i / dz^2 with z = [x, u]: [..., 10, 10] (continuous f).

    The Euler step's is ``dt`` times this. ``lam``: [..., 8], a co-state.
    """
    X, U, lead = _states_inputs(x, u)
    lam = as_float_array(lam, "lam", (NX,), "co-state, one weight per state equation")
    if lam.shape[:-1] != lead:
        raise InputError(f"lam must have the leading shape of x {lead}, got {lam.shape}")
    H = np.empty((X.shape[0], NX + NU, NX + NU))
    _hessian_batch(X, U, _param_array(params), lam.reshape(-1, NX), H)
    return H.reshape(*lead, NX + NU, NX + NU)


def rollout(x0, U, *, dt: float, params: Params | None = None) -> np.ndarray:
    """Open-loop Euler rollout from x0: [8] under U: [T, 2] -> X: [T+1, 8]."""
    dt = check_dt(dt)
    x0 = as_float_array(x0, "x0", (NX,), "initial state")
    U = as_float_array(U, "U", (NU,), "input sequence [Fs, Fd]")
    if x0.ndim != 1 or U.ndim != 2:
        raise InputError(f"x0 must be [8] and U [T, 2], got {x0.shape} and {U.shape}")
    X = np.empty((U.shape[0] + 1, NX))
    rollout_into(x0, U, _param_array(params), dt, X)
    return X
