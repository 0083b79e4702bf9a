"""Discrete-time models as the trajectory solvers see them (``DiscreteModel``).

A model x[t+1] = F(x[t], u[t]) offers, for a trajectory X: [T+1, n], U: [T, m]:

  rollout(x0, U)                   -> X [T+1, n]       open loop
  closed_loop(X, U, K, sigma, g)   -> X+, U+           u+ = u + g sigma + K (x+ - x) (report 3.9)
  linearize(X, U)                  -> A [T, n, n], B [T, n, m]
  second_order(X, U, lam)          -> Hxx [T, n, n], Huu [T, m, m], Hux [T, m, n]
                                      = sum_i lam[t+1, i] d^2 F_i / d(x, u)^2 at stage t
  structure                        the nonzeros of A - I and B (``lqr.Structure``), or None
  riccati_into(A, B, Q, ...)       optional: the model's own compiled ``lqr.riccati_into``
                                   (same arguments without the structure's)

``EulerQuadrotor`` is the report's model (explicit Euler of f, compiled kernels);
``LinearModel`` is an affine model F = A x + B u + c, used to test the solvers against
closed-form LQ answers.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numba
import numpy as np

from quadmj import lqr
from quadmj import model as qm
from quadmj.errors import InputError
from quadmj.params import Params
from quadmj.riccati_quadrotor import riccati_values_into

__all__ = ["DiscreteModel", "EulerQuadrotor", "LinearModel"]


@runtime_checkable
class DiscreteModel(Protocol):
    """What the trajectory solvers need of a model x[t+1] = F(x[t], u[t]) (see the module
    docstring for shapes). ``structure``: where A - I and B can be nonzero (None: unknown,
    found from the data)."""

    nx: int
    nu: int
    structure: lqr.Structure | None

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray: ...

    def closed_loop(
        self, X: np.ndarray, U: np.ndarray, K: np.ndarray, sigma: np.ndarray, gamma: float
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def linearize(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def second_order(
        self, X: np.ndarray, U: np.ndarray, lam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


_jit = numba.njit(cache=True, nogil=True)


@numba.njit(
    "void(f8[:, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8, f8[::1], f8, f8[:, ::1], "
    "f8[:, ::1])",
    cache=True,
    nogil=True,
)
def _quad_closed_loop_into(X, U, K, sigma, gamma, p, dt, Xn, Un):
    T, n, m = U.shape[0], X.shape[1], U.shape[1]
    for i in range(n):
        Xn[0, i] = X[0, i]
    for t in range(T):
        for i in range(m):
            acc = U[t, i] + gamma * sigma[t, i]
            for j in range(n):
                acc += K[t, i, j] * (Xn[t, j] - X[t, j])
            Un[t, i] = acc
        qm.put_row(Xn, t + 1, qm.step_row(Xn, t, Un, t, p, dt))


@_jit
def _quad_second_order_into(X, U, p, dt, lam, Hxx, Huu, Hux):
    H = np.empty((10, 10))
    for t in range(U.shape[0]):
        qm.hessian_contract_into(X[t], U[t], p, lam[t + 1], H)
        for i in range(8):
            for j in range(8):
                Hxx[t, i, j] = dt * H[i, j]
        for i in range(2):
            for j in range(2):
                Huu[t, i, j] = dt * H[8 + i, 8 + j]
            for j in range(8):
                Hux[t, i, j] = dt * H[8 + i, j]


def _diagonal(M: np.ndarray) -> bool:
    """Whether the square matrix M has no nonzero off its diagonal."""
    return not np.any(M - np.diag(np.diag(M)))


def _c(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one): the compiled
    kernels have explicit signatures."""
    return np.ascontiguousarray(a, dtype=np.float64)


# The structure of the Euler step's Jacobians (model.JACOBIAN_NONZEROS, checked equal in the
# tests) as tuples: compile-time constants for the compiler, which then unrolls every loop
# of the Riccati pass over them (~20 % faster than the same pass on index arrays).
_DK = (0, 1, 2, 3, 4, 4, 4, 5, 5, 5, 6, 6)
_DJ = (4, 5, 6, 7, 2, 3, 6, 2, 3, 6, 2, 3)
_BK = (4, 5, 6, 7)
_BJ = (0, 0, 0, 1)
assert all(k != j for k, j in zip(_DK, _DJ))  # D's nonzeros are A's off-diagonal entries


@numba.njit(
    "i8(f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], "
    "f8[:, ::1], f8[:, ::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, ::1])",
    cache=True,
    nogil=True,
    error_model="numpy",
)
def _quad_riccati_into(A, B, Q, R, S, q, r, QT, qT, K, sigma, P, p):
    return lqr._riccati_pass(8, 2, A, B, _DK, _DJ, _BK, _BJ, Q, R, S, q, r, QT, qT, K, sigma, P, p)


# The regularized Newton direction in one compiled call (``EulerQuadrotor.direction_into``):
# a backward loop linearizes each stage (keeping only the 12 + 4 nonzeros of D = A - I and
# B, not [T, 8, 8] Jacobians), takes the cost's gradients q, r and the co-states; then the
# Riccati pass on those nonzeros; then a forward loop rolls the law out on the
# linearization and accumulates dJ. The same arithmetic as ``linearize`` +
# ``TrackingCost.gradients`` + ``lqr.costates_into`` + ``riccati_into`` + ``forward_into``;
# the Riccati pass is the generated straight-line one (``quadmj.riccati_gen``).
_F1, _F2, _F3 = "f8[::1]", "f8[:, ::1]", "f8[:, :, ::1]"


@numba.njit(inline="always")
def _weighted(v, M, j, diag):
    """sum_i v[i] M[i, j]; for a diagonal M (``diag``) just v[j] M[j, j], the same number
    (the other terms are exact zeros)."""
    if diag:
        return v[j] * M[j, j]
    acc = 0.0
    for i in range(v.shape[0]):
        acc += v[i] * M[i, j]
    return acc


@numba.njit(
    f"i8({_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F1}, f8, "
    f"{_F3}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F1}, b1)",
    cache=True,
    nogil=True,
    error_model="numpy",
)
def _quad_direction_into(X, U, xr, ur, Q, R, QT, p, dt, K, sigma, dX, dU, Dv, Bv, q, r, out, diag):
    T = U.shape[0]
    S0 = np.zeros((2, 8))
    lam_n, lam = np.empty(8), np.empty(8)  # lam[t+1], lam[t]
    qT = np.empty(8)
    ex, eu = np.empty(8), np.empty(2)
    for i in range(8):
        ex[i] = X[T, i] - xr[T, i]
    for i in range(8):
        acc = 0.0
        for j in range(8):
            acc += QT[i, j] * ex[j]
        qT[i] = acc
        lam_n[i] = acc
    grad2 = 0.0
    for t in range(T - 1, -1, -1):
        dv, bv = qm.jacobian_values(
            X[t, 0], X[t, 1], X[t, 2], X[t, 3], X[t, 4], X[t, 5], X[t, 6], X[t, 7],
            U[t, 0], U[t, 1], p,
        )  # fmt: skip
        for e in range(12):
            Dv[t, e] = dv[e] * dt
        for e in range(4):
            Bv[t, e] = bv[e] * dt
        # q = Q (x - xr), r = R (u - ur) (Q, R symmetric: rows as columns)
        for i in range(8):
            ex[i] = X[t, i] - xr[t, i]
        for i in range(2):
            eu[i] = U[t, i] - ur[t, i]
        for j in range(8):
            q[t, j] = _weighted(ex, Q, j, diag)
        for j in range(2):
            acc = 0.0
            for i in range(2):
                acc += eu[i] * R[i, j]
            r[t, j] = acc
        # reduced gradient r + B' lam+ (logged) and co-state lam = q + A' lam+
        for j in range(2):
            acc = r[t, j]
            for e in range(4):
                if _BJ[e] == j:
                    acc += Bv[t, e] * lam_n[_BK[e]]
            grad2 += acc * acc
        for i in range(8):
            lam[i] = q[t, i] + lam_n[i]
        for e in range(12):
            lam[_DJ[e]] += Dv[t, e] * lam_n[_DK[e]]
        lam_n, lam = lam, lam_n
    no_P, no_p = np.empty((0, 8, 8)), np.empty((0, 8))  # the law only
    failed = riccati_values_into(Dv, Bv, Q, R, S0, q, r, QT, qT, K, sigma, no_P, no_p)
    if failed >= 0:
        return failed
    # forward: du = K dx + sigma, dx+ = dx + D dx + B du, from dx = 0; and dJ
    for i in range(8):
        dX[0, i] = 0.0
    s_x, s_u, du2, k_finite = 0.0, 0.0, 0.0, True
    for t in range(T):
        for i in range(2):
            acc = sigma[t, i]
            for j in range(8):
                acc += K[t, i, j] * dX[t, j]
                k_finite &= np.isfinite(K[t, i, j])
            dU[t, i] = acc
            du2 += acc * acc
        for i in range(8):
            dX[t + 1, i] = dX[t, i]
        for e in range(12):
            dX[t + 1, _DK[e]] += Dv[t, e] * dX[t, _DJ[e]]
        for e in range(4):
            dX[t + 1, _BK[e]] += Bv[t, e] * dU[t, _BJ[e]]
        for i in range(8):
            s_x += q[t, i] * dX[t, i]
        for i in range(2):
            s_u += r[t, i] * dU[t, i]
    s_T = 0.0
    for i in range(8):
        s_T += qT[i] * dX[T, i]
    out[0] = s_x + s_u + s_T
    out[1] = np.sqrt(grad2)
    out[2] = np.sqrt(du2)
    out[3] = 1.0 if k_finite else 0.0
    return -1


@numba.njit(
    f"f8({_F2}, {_F2}, {_F3}, {_F2}, f8, {_F1}, f8, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, "
    f"{_F2}, {_F2}, b1)",
    cache=True,
    nogil=True,
)
def _quad_closed_loop_cost_into(X, U, K, sigma, gamma, p, dt, xr, ur, Q, R, QT, Xn, Un, diag):
    """``_quad_closed_loop_into`` with the tracking cost J(Xn, Un) of ``quadmj.cost``
    accumulated on the way (inf if it is not finite); ``diag``: Q is diagonal."""
    T = U.shape[0]
    for i in range(8):
        Xn[0, i] = X[0, i]
    ex, eu = np.empty(8), np.empty(2)
    Jx, Ju = 0.0, 0.0
    for t in range(T):
        for i in range(2):
            acc = U[t, i] + gamma * sigma[t, i]
            for j in range(8):
                acc += K[t, i, j] * (Xn[t, j] - X[t, j])
            Un[t, i] = acc
        qm.put_row(Xn, t + 1, qm.step_row(Xn, t, Un, t, p, dt))
        for i in range(8):
            ex[i] = Xn[t, i] - xr[t, i]
        for i in range(2):
            eu[i] = Un[t, i] - ur[t, i]
        for j in range(8):
            Jx += _weighted(ex, Q, j, diag) * ex[j]
        for j in range(2):
            acc = 0.0
            for i in range(2):
                acc += eu[i] * R[i, j]
            Ju += acc * eu[j]
    JT = 0.0
    for i in range(8):
        ex[i] = Xn[T, i] - xr[T, i]
    for i in range(8):
        acc = 0.0
        for j in range(8):
            acc += QT[i, j] * ex[j]
        JT += ex[i] * acc
    J = 0.5 * (Jx + Ju + JT)
    return J if np.isfinite(J) else np.inf


class EulerQuadrotor:
    """The report's discrete model x[t+1] = x[t] + dt f(x[t], u[t]) (n = 8, m = 2)."""

    nx = qm.NX
    nu = qm.NU
    structure = lqr.Structure.from_indices(
        *zip(*qm.JACOBIAN_NONZEROS[0]), *zip(*qm.JACOBIAN_NONZEROS[1])
    )

    def __init__(self, params: Params | None = None, *, dt: float) -> None:
        self.params = params or Params()
        self.dt = qm.check_dt(dt)
        self._p = self.params.as_array()

    def __repr__(self) -> str:
        return f"EulerQuadrotor(dt={self.dt}, params={self.params})"

    @staticmethod
    def riccati_into(A, B, Q, R, S, q, r, QT, qT, K, sigma, P, p) -> int:
        """``lqr.riccati_into`` on this model's linearization (A, B of ``linearize``), with
        n = 8, m = 2 and the structure of ``structure`` built into the compiled code (the
        generated straight-line pass, ``quadmj.riccati_gen``, for constant Q, R, S)."""
        if Q.shape[0] == R.shape[0] == S.shape[0] == 1:
            Dv = np.ascontiguousarray(A[:, _DK, _DJ])  # the nonzeros of A - I (off-diagonal)
            Bv = np.ascontiguousarray(B[:, _BK, _BJ])
            return riccati_values_into(Dv, Bv, Q[0], R[0], S[0], q, r, QT, qT, K, sigma, P, p)
        return _quad_riccati_into(A, B, Q, R, S, q, r, QT, qT, K, sigma, P, p)

    def direction_into(self, X, U, cost, K, sigma, dX, dU, scratch):
        """The regularized Newton direction at (X, U) for ``cost`` (a
        ``quadmj.cost.TrackingCost``) in one compiled pass: writes K [T, 2, 8],
        sigma [T, 2], dX [T+1, 8], dU [T, 2] (the same as linearize, the cost's gradients,
        the co-states, ``riccati_into`` and ``lqr.forward_into``) and returns
        (failed stage or -1, dJ, ||dJ/dU||, ||dU||, whether K is finite); ``scratch``:
        ``direction_scratch(T)``."""
        out = np.zeros(4)
        failed = _quad_direction_into(
            _c(X), _c(U), cost.x_ref, cost.u_ref, cost.Q, cost.R, cost.QT, self._p, self.dt,
            K, sigma, dX, dU, *scratch, out, _diagonal(cost.Q),
        )  # fmt: skip
        return int(failed), float(out[0]), float(out[1]), float(out[2]), bool(out[3])

    @staticmethod
    def direction_scratch(T: int) -> tuple[np.ndarray, ...]:
        """Buffers of ``direction_into`` for T stages: the nonzeros of D [T, 12] and
        B [T, 4] per stage, q [T, 8], r [T, 2]."""
        return np.empty((T, 12)), np.empty((T, 4)), np.empty((T, 8)), np.empty((T, 2))

    def closed_loop_cost(self, X, U, K, sigma, gamma: float, cost):
        """``closed_loop`` and the tracking cost J of its trajectory (inf if not finite)
        in one compiled pass: (X+, U+, J)."""
        X, U = _c(X), _c(U)
        Xn, Un = np.empty_like(X), np.empty_like(U)
        J = _quad_closed_loop_cost_into(
            X, U, _c(K), _c(sigma), float(gamma), self._p, self.dt, cost.x_ref, cost.u_ref,
            cost.Q, cost.R, cost.QT, Xn, Un, _diagonal(cost.Q),
        )  # fmt: skip
        return Xn, Un, float(J)

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        X = np.empty((len(U) + 1, self.nx))
        qm.rollout_into(
            np.ascontiguousarray(x0, float), np.ascontiguousarray(U, float), self._p, self.dt, X
        )
        return X

    def closed_loop(self, X, U, K, sigma, gamma: float):
        X, U, K, sigma = _c(X), _c(U), _c(K), _c(sigma)
        Xn = np.empty_like(X)
        Un = np.empty_like(U)
        _quad_closed_loop_into(X, U, K, sigma, float(gamma), self._p, self.dt, Xn, Un)
        return Xn, Un

    def linearize(self, X, U):
        X, U = _c(X), _c(U)
        T = len(U)
        A = np.empty((T, self.nx, self.nx))
        B = np.empty((T, self.nx, self.nu))
        qm.jacobians_batch(X, U, self._p, self.dt, A, B)
        return A, B

    def second_order(self, X, U, lam):
        T = len(U)
        Hxx = np.empty((T, self.nx, self.nx))
        Huu = np.empty((T, self.nu, self.nu))
        Hux = np.empty((T, self.nu, self.nx))
        _quad_second_order_into(X, U, self._p, self.dt, lam, Hxx, Huu, Hux)
        return Hxx, Huu, Hux


class LinearModel:
    """Affine model x[t+1] = A x[t] + B u[t] + c (time-invariant A: [n, n], B: [n, m])."""

    def __init__(self, A, B, c=None, *, dt: float = 1.0) -> None:
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.B = np.ascontiguousarray(B, dtype=np.float64)
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.ndim != 2 or self.B.shape[0] != n:
            raise InputError(f"A must be [n, n] and B [n, m], got {self.A.shape}, {self.B.shape}")
        self.c = np.zeros(n) if c is None else np.asarray(c, dtype=np.float64)
        self.nx, self.nu = n, self.B.shape[1]
        self.structure = lqr.Structure.of(self.A[None], self.B[None])
        self.dt = float(dt)

    def rollout(self, x0, U):
        X = np.empty((len(U) + 1, self.nx))
        X[0] = x0
        for t in range(len(U)):
            X[t + 1] = self.A @ X[t] + self.B @ U[t] + self.c
        return X

    def closed_loop(self, X, U, K, sigma, gamma: float):
        Xn = np.empty_like(X)
        Un = np.empty_like(U)
        Xn[0] = X[0]
        for t in range(len(U)):
            Un[t] = U[t] + gamma * sigma[t] + K[t] @ (Xn[t] - X[t])
            Xn[t + 1] = self.A @ Xn[t] + self.B @ Un[t] + self.c
        return Xn, Un

    def linearize(self, X, U):
        T = len(U)
        return np.repeat(self.A[None], T, 0), np.repeat(self.B[None], T, 0)

    def second_order(self, X, U, lam):
        T = len(U)
        return (
            np.zeros((T, self.nx, self.nx)),
            np.zeros((T, self.nu, self.nu)),
            np.zeros((T, self.nu, self.nx)),
        )
