"""Finite-horizon (affine) LQR: the Riccati recursion shared by Newton, TV-LQR and MPC.

Notation: n states, m inputs, T stages; time-varying matrices are stacked along axis 0.
A constant weight may be passed with a leading length of 1 (it is used at every stage).

  A: [T, n, n]   B: [T, n, m]           dynamics  dx[t+1] = A[t] dx[t] + B[t] du[t]
  Q: [T|1, n, n] R: [T|1, m, m] S: [T|1, m, n]   stage cost 1/2 [dx; du]' [[Q, S'], [S, R]] [dx; du]
  q: [T, n]      r: [T, m]                       plus q[t]' dx + r[t]' du
  QT: [n, n]     qT: [n]                         terminal 1/2 dx' QT dx + qT' dx

The optimal law is du[t] = K[t] dx[t] + sigma[t] with, backwards from P[T] = QT, p[T] = qT
(the standard affine recursion; the report's printed (3.8) is garbled):

  H = R + B' P+ B,   G = S + B' P+ A,   h = r + B' p+
  K = -H^-1 G,       sigma = -H^-1 h
  P = Q + A' P+ A - G' H^-1 G = Q + A' P+ A + G' K     (kept exactly symmetric)
  p = q + A' p+ + G' sigma

and the optimal cost-to-go from dx at stage t is 1/2 dx' P[t] dx + p[t]' dx + const.
P is kept exactly symmetric (only its upper triangle is computed, then mirrored), which
keeps it symmetric positive semi-definite over 10^5 steps; H is factored by Cholesky, and
a stage where H is not positive definite stops the recursion and is reported (the LQ
problem has no minimum).
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from quadmj.errors import InputError

__all__ = ["RiccatiResult", "riccati", "tvlqr"]

_jit = numba.njit(cache=True, nogil=True)


@_jit
def riccati_into(A, B, Q, R, S, q, r, QT, qT, K, sigma, P, p):
    """Backward affine Riccati pass (see the module docstring); writes K [T, m, n],
    sigma [T, m], P [T+1, n, n], p [T+1, n]. Returns -1 on success, else the stage t at
    which H = R + B' P B was not positive definite."""
    T, n, m = B.shape[0], B.shape[1], B.shape[2]
    PA = np.empty((n, n))
    PB = np.empty((n, m))
    H = np.empty((m, m))
    G = np.empty((m, n))
    h = np.empty(m)
    W = np.empty((m, n + 1))
    Lc = np.zeros((m, m))
    # (explicit loops: numba compiles an array-into-slice assignment slowly, ~3 s each)
    for i in range(n):
        for j in range(n):
            P[T, i, j] = QT[i, j]
        p[T, i] = qT[i]
    for t in range(T - 1, -1, -1):
        At, Bt, Pn, pn = A[t], B[t], P[t + 1], p[t + 1]
        Qt = Q[t if Q.shape[0] > 1 else 0]
        Rt = R[t if R.shape[0] > 1 else 0]
        St = S[t if S.shape[0] > 1 else 0]
        # PA = P+ A, PB = P+ B
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += Pn[i, k] * At[k, j]
                PA[i, j] = acc
            for j in range(m):
                acc = 0.0
                for k in range(n):
                    acc += Pn[i, k] * Bt[k, j]
                PB[i, j] = acc
        # H = R + B' P+ B, G = S + B' P+ A, h = r + B' p+
        for i in range(m):
            for j in range(m):
                acc = Rt[i, j]
                for k in range(n):
                    acc += Bt[k, i] * PB[k, j]
                H[i, j] = acc
            for j in range(n):
                acc = St[i, j]
                for k in range(n):
                    acc += PB[k, i] * At[k, j]
                G[i, j] = acc
            acc = r[t, i]
            for k in range(n):
                acc += Bt[k, i] * pn[k]
            h[i] = acc
        # Cholesky H = Lc Lc' (H symmetrized)
        for i in range(m):
            for j in range(i + 1):
                acc = 0.5 * (H[i, j] + H[j, i])
                for k in range(j):
                    acc -= Lc[i, k] * Lc[j, k]
                if i == j:
                    if not acc > 0.0:
                        return t
                    Lc[i, i] = np.sqrt(acc)
                else:
                    Lc[i, j] = acc / Lc[j, j]
        # [K | sigma] = -H^-1 [G | h]: forward then backward substitution on W = [G | h]
        for i in range(m):
            for j in range(n):
                W[i, j] = G[i, j]
            W[i, n] = h[i]
        for j in range(n + 1):
            for i in range(m):  # Lc y = w
                acc = W[i, j]
                for k in range(i):
                    acc -= Lc[i, k] * W[k, j]
                W[i, j] = acc / Lc[i, i]
            for i in range(m - 1, -1, -1):  # Lc' z = y
                acc = W[i, j]
                for k in range(i + 1, m):
                    acc -= Lc[k, i] * W[k, j]
                W[i, j] = acc / Lc[i, i]
        Kt, st = K[t], sigma[t]
        for i in range(m):
            for j in range(n):
                Kt[i, j] = -W[i, j]
            st[i] = -W[i, n]
        # P = Q + A' P+ A + G' K ; p = q + A' p+ + G' sigma
        Pt, pt = P[t], p[t]
        for i in range(n):
            for j in range(i, n):
                acc = Qt[i, j]
                for k in range(n):
                    acc += At[k, i] * PA[k, j]
                for k in range(m):
                    acc += G[k, i] * Kt[k, j]
                Pt[i, j] = acc
            acc = q[t, i]
            for k in range(n):
                acc += At[k, i] * pn[k]
            for k in range(m):
                acc += G[k, i] * st[k]
            pt[i] = acc
        for i in range(n):  # symmetric by construction: mirror the upper triangle
            for j in range(i + 1, n):
                Pt[j, i] = Pt[i, j]
    return -1


@_jit
def forward_into(A, B, K, sigma, dx0, dX, dU):
    """Roll the affine law out on the linear model: dX [T+1, n], dU [T, m] from dX[0] = dx0."""
    T, n, m = B.shape[0], B.shape[1], B.shape[2]
    for i in range(n):
        dX[0, i] = dx0[i]
    for t in range(T):
        for i in range(m):
            acc = sigma[t, i]
            for j in range(n):
                acc += K[t, i, j] * dX[t, j]
            dU[t, i] = acc
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += A[t, i, j] * dX[t, j]
            for j in range(m):
                acc += B[t, i, j] * dU[t, j]
            dX[t + 1, i] = acc


@_jit
def costates_into(A, q, qT, lam):
    """Co-states of a stage-wise linearization: lam[T] = qT, lam[t] = q[t] + A[t]' lam[t+1]."""
    T, n = A.shape[0], A.shape[1]
    for i in range(n):
        lam[T, i] = qT[i]
    for t in range(T - 1, -1, -1):
        for i in range(n):
            acc = q[t, i]
            for k in range(n):
                acc += A[t, k, i] * lam[t + 1, k]
            lam[t, i] = acc


@dataclasses.dataclass(frozen=True)
class RiccatiResult:
    """K: [T, m, n], sigma: [T, m], P: [T+1, n, n], p: [T+1, n]; ``failed_stage`` is the
    stage where H was not positive definite (None on success; the arrays are then valid
    only after that stage)."""

    K: np.ndarray
    sigma: np.ndarray
    P: np.ndarray
    p: np.ndarray
    failed_stage: int | None

    @property
    def ok(self) -> bool:
        return self.failed_stage is None


def _stack(name: str, M, T: int, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.ascontiguousarray(M, dtype=np.float64)
    if arr.shape == shape:
        arr = arr[None]
    if arr.ndim != len(shape) + 1 or arr.shape[1:] != shape or arr.shape[0] not in (1, T):
        raise InputError(
            f"{name} must be {list(shape)} or [T={T}, {', '.join(map(str, shape))}], "
            f"got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite")
    return arr


def riccati(A, B, Q, R, QT, *, S=None, q=None, r=None, qT=None) -> RiccatiResult:
    """Solve the finite-horizon affine LQ problem of the module docstring.

    A: [T, n, n], B: [T, n, m]; Q, R, S constant or stacked; q, r, qT default to zero.
    """
    A = np.ascontiguousarray(A, dtype=np.float64)
    B = np.ascontiguousarray(B, dtype=np.float64)
    if A.ndim != 3 or A.shape[1] != A.shape[2] or B.ndim != 3 or B.shape[:2] != A.shape[:2]:
        raise InputError(f"A must be [T, n, n] and B [T, n, m], got {A.shape} and {B.shape}")
    T, n, m = B.shape
    Q = _stack("Q", Q, T, (n, n))
    R = _stack("R", R, T, (m, m))
    S = _stack("S", np.zeros((m, n)) if S is None else S, T, (m, n))
    q = np.zeros((T, n)) if q is None else np.ascontiguousarray(q, dtype=np.float64)
    r = np.zeros((T, m)) if r is None else np.ascontiguousarray(r, dtype=np.float64)
    QT = np.ascontiguousarray(QT, dtype=np.float64)
    qT = np.zeros(n) if qT is None else np.ascontiguousarray(qT, dtype=np.float64)
    if q.shape != (T, n) or r.shape != (T, m) or QT.shape != (n, n) or qT.shape != (n,):
        raise InputError(
            f"q must be [{T}, {n}], r [{T}, {m}], QT [{n}, {n}], qT [{n}]; got {q.shape}, "
            f"{r.shape}, {QT.shape}, {qT.shape}"
        )
    K = np.empty((T, m, n))
    sigma = np.empty((T, m))
    P = np.empty((T + 1, n, n))
    p = np.empty((T + 1, n))
    failed = riccati_into(A, B, Q, R, S, q, r, QT, qT, K, sigma, P, p)
    return RiccatiResult(K, sigma, P, p, None if failed < 0 else int(failed))


def tvlqr(A, B, Q, R, QT) -> RiccatiResult:
    """Time-varying LQR gains about a trajectory: du = K[t] dx (sigma = 0, p = 0)."""
    return riccati(A, B, Q, R, QT)
