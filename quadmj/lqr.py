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
import functools
from typing import NamedTuple

import numba
import numpy as np

from quadmj.errors import InputError

__all__ = ["RiccatiResult", "Structure", "costates", "forward", "riccati", "tvlqr"]

# Compiled with explicit signatures (C-contiguous float64 arrays, int64 index arrays): they
# load from numba's on-disk cache when this module is imported, not at the first solve.
_jit = functools.partial(numba.njit, cache=True, nogil=True, error_model="numpy")
_F1, _F2, _F3, _I1 = "f8[::1]", "f8[:, ::1]", "f8[:, :, ::1]", "i8[::1]"
_STRUCT = f"{_I1}, {_I1}, {_I1}, {_I1}"


class Structure(NamedTuple):
    """Where A = I + D and B may be nonzero, as index pairs: D[dk[e], dj[e]] and
    B[bk[e], bj[e]] (int64 [nd] and [nb]); every other entry of D and B is exactly zero at
    every stage. The kernels skip the rest: for the quadrotor, D has 12 nonzeros of 64
    and B 4 of 16, which makes a Riccati step ~2.5x cheaper than the dense one."""

    dk: np.ndarray
    dj: np.ndarray
    bk: np.ndarray
    bj: np.ndarray

    @classmethod
    def of(cls, A, B) -> Structure:
        """The nonzeros of D = A - I and of B at any stage (A: [T|1, n, n], B: [T|1, n, m])."""
        A = np.asarray(A, dtype=np.float64)
        B = np.asarray(B, dtype=np.float64)
        n = A.shape[-1]
        dk, dj = np.nonzero(np.any(A.reshape(-1, n, n) != np.eye(n), axis=0))
        bk, bj = np.nonzero(np.any(B.reshape(-1, *B.shape[-2:]) != 0.0, axis=0))
        return cls.from_indices(dk, dj, bk, bj)

    @classmethod
    def dense(cls, n: int, m: int) -> Structure:
        """Every entry (no structure)."""
        dk, dj = np.nonzero(np.ones((n, n), bool))
        bk, bj = np.nonzero(np.ones((n, m), bool))
        return cls.from_indices(dk, dj, bk, bj)

    @classmethod
    def from_indices(cls, dk, dj, bk, bj) -> Structure:
        return cls(*(np.ascontiguousarray(a, dtype=np.int64) for a in (dk, dj, bk, bj)))

    def covers(self, A, B) -> bool:
        """Whether every nonzero of A - I and B lies in this structure."""
        other = Structure.of(A, B)
        mine_d = set(zip(self.dk.tolist(), self.dj.tolist()))
        mine_b = set(zip(self.bk.tolist(), self.bj.tolist()))
        return (
            set(zip(other.dk.tolist(), other.dj.tolist())) <= mine_d
            and set(zip(other.bk.tolist(), other.bj.tolist())) <= mine_b
        )


_RICCATI_SIG = (
    f"i8({_F3}, {_F3}, {_STRUCT}, {_F3}, {_F3}, {_F3}, {_F2}, {_F2}, {_F2}, {_F1}, "
    f"{_F3}, {_F2}, {_F3}, {_F2})"
)


@numba.njit(inline="always")
def riccati_pass_values(n, m, Dv, Bv, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p):
    """The backward pass of ``riccati_into`` on A = I + D and B given by their nonzeros per
    stage, D[t, dk[e], dj[e]] = Dv[t, e] and B[t, bk[e], bj[e]] = Bv[t, e] (Dv: [T, nd],
    Bv: [T, nb]); inlined into each compiled caller. With n, m and the structure
    compile-time constants (tuples) the compiler unrolls every small loop (2x faster).
    Returns -1, or the stage where H was not positive definite."""
    T = Bv.shape[0]
    nd, nb = len(dk), len(bk)  # arrays, or tuples that the compiler knows (constants)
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
        Pn, pn, dv = P[t + 1], p[t + 1], Dv[t]
        Qt = Q[t if Q.shape[0] > 1 else 0]
        Rt = R[t if R.shape[0] > 1 else 0]
        St = S[t if S.shape[0] > 1 else 0]
        # PA = P+ A = P+ + P+ D, PB = P+ B
        for i in range(n):
            for j in range(n):
                PA[i, j] = Pn[i, j]
            for j in range(m):
                PB[i, j] = 0.0
        for e in range(nd):
            k, j, v = dk[e], dj[e], dv[e]
            for i in range(n):
                PA[i, j] += Pn[k, i] * v  # P+ symmetric: row access
        for e in range(nb):
            k, j = bk[e], bj[e]
            v = Bv[t, e]
            for i in range(n):
                PB[i, j] += Pn[k, i] * v
        # H = R + B' P+ B, G = S + B' P+ A, h = r + B' p+
        for i in range(m):
            for j in range(m):
                H[i, j] = Rt[i, j]
            for j in range(n):
                G[i, j] = St[i, j]
            h[i] = r[t, i]
        for e in range(nb):
            k, i = bk[e], bj[e]
            v = Bv[t, e]
            for j in range(m):
                H[i, j] += v * PB[k, j]
            for j in range(n):
                G[i, j] += v * PA[k, j]
            h[i] += v * pn[k]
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
        # P = Q + A' P+ A + G' K with A' (P+ A) = PA + D' PA (upper triangle);
        # p = q + A' p+ + G' sigma = q + p+ + D' p+ + G' sigma
        Pt, pt = P[t], p[t]
        for i in range(n):
            for j in range(i, n):
                acc = Qt[i, j] + PA[i, j]
                for k in range(m):
                    acc += G[k, i] * Kt[k, j]
                Pt[i, j] = acc
            acc = q[t, i] + pn[i]
            for k in range(m):
                acc += G[k, i] * st[k]
            pt[i] = acc
        for e in range(nd):
            k, i, v = dk[e], dj[e], dv[e]
            for j in range(i, n):
                Pt[i, j] += v * PA[k, j]
            pt[i] += v * pn[k]
        for i in range(n):  # symmetric by construction: mirror the upper triangle
            for j in range(i + 1, n):
                Pt[j, i] = Pt[i, j]
    return -1


@numba.njit(inline="always")
def _riccati_pass(n, m, A, B, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p):
    # ``riccati_pass_values`` on the nonzeros of A - I and B, taken out first.
    T, nd, nb = B.shape[0], len(dk), len(bk)
    Dv = np.empty((T, nd))
    Bv = np.empty((T, nb))
    for t in range(T):
        for e in range(nd):
            k, j = dk[e], dj[e]
            Dv[t, e] = A[t, k, j] - 1.0 if k == j else A[t, k, j]
        for e in range(nb):
            Bv[t, e] = B[t, bk[e], bj[e]]
    return riccati_pass_values(n, m, Dv, Bv, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def riccati_into(A, B, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p):
    """Backward affine Riccati pass (see the module docstring) on A = I + D, B with the
    nonzeros (dk, dj), (bk, bj) (``Structure``); writes K [T, m, n], sigma [T, m],
    P [T+1, n, n], p [T+1, n]. Returns -1 on success, else the stage t at which
    H = R + B' P B was not positive definite. (Compiled on first use; the quadrotor's
    solvers use ``riccati_into_8x2``.)"""
    n, m = B.shape[1], B.shape[2]
    return _riccati_pass(n, m, A, B, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def riccati_into_8x2(A, B, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p):
    """``riccati_into`` compiled for n = 8 states and m = 2 inputs (compiled on first use;
    the quadrotor's own, with its structure built in, is ``EulerQuadrotor.riccati_into``)."""
    return _riccati_pass(8, 2, A, B, dk, dj, bk, bj, Q, R, S, q, r, QT, qT, K, sigma, P, p)


def riccati_kernel(n: int, m: int):
    """The compiled Riccati pass for n states and m inputs (a specialized one for 8, 2)."""
    return riccati_into_8x2 if (n, m) == (8, 2) else riccati_into


@_jit(f"void({_F3}, {_F3}, {_STRUCT}, {_F3}, {_F2}, {_F1}, {_F2}, {_F2})")
def forward_into(A, B, dk, dj, bk, bj, K, sigma, dx0, dX, dU):
    """Roll the affine law du = K dx + sigma out on dx+ = A dx + B du (A = I + D, B with
    the nonzeros of ``Structure``): dX [T+1, n], dU [T, m] from dX[0] = dx0."""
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
            dX[t + 1, i] = dX[t, i]
        for e in range(dk.shape[0]):
            k, j = dk[e], dj[e]
            v = A[t, k, j] - 1.0 if k == j else A[t, k, j]
            dX[t + 1, k] += v * dX[t, j]
        for e in range(bk.shape[0]):
            k, j = bk[e], bj[e]
            dX[t + 1, k] += B[t, k, j] * dU[t, j]


@_jit(f"void({_F3}, {_I1}, {_I1}, {_F2}, {_F1}, {_F2})")
def costates_into(A, dk, dj, q, qT, lam):
    """Co-states of a stage-wise linearization: lam[T] = qT, lam[t] = q[t] + A[t]' lam[t+1]
    (A = I + D with D's nonzeros at (dk, dj))."""
    T, n = A.shape[0], A.shape[1]
    for i in range(n):
        lam[T, i] = qT[i]
    for t in range(T - 1, -1, -1):
        for i in range(n):
            lam[t, i] = q[t, i] + lam[t + 1, i]
        for e in range(dk.shape[0]):
            k, i = dk[e], dj[e]
            v = A[t, k, i] - 1.0 if k == i else A[t, k, i]
            lam[t, i] += v * lam[t + 1, k]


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


def riccati(
    A, B, Q, R, QT, *, S=None, q=None, r=None, qT=None, structure: Structure | None = None
) -> RiccatiResult:
    """Solve the finite-horizon affine LQ problem of the module docstring.

    A: [T, n, n], B: [T, n, m]; Q, R, S constant or stacked; q, r, qT default to zero.
    ``structure``: the nonzeros of A - I and B (default: found in A and B).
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
    st = structure or Structure.of(A, B)
    failed = riccati_kernel(n, m)(A, B, *st, Q, R, S, q, r, QT, qT, K, sigma, P, p)
    return RiccatiResult(K, sigma, P, p, None if failed < 0 else int(failed))


def tvlqr(A, B, Q, R, QT) -> RiccatiResult:
    """Time-varying LQR gains about a trajectory: du = K[t] dx (sigma = 0, p = 0)."""
    return riccati(A, B, Q, R, QT)


def forward(A, B, K, sigma, dx0, *, structure: Structure | None = None):
    """The affine law rolled out on the linear model: (dX [T+1, n], dU [T, m]) from dx0 [n]."""
    A, B, K, sigma, dx0 = (np.ascontiguousarray(a, dtype=np.float64) for a in (A, B, K, sigma, dx0))
    T, n, m = B.shape
    dX, dU = np.empty((T + 1, n)), np.empty((T, m))
    forward_into(A, B, *(structure or Structure.of(A, B)), K, sigma, dx0, dX, dU)
    return dX, dU


def costates(A, q, qT, *, structure: Structure | None = None) -> np.ndarray:
    """lam [T+1, n]: lam[T] = qT, lam[t] = q[t] + A[t]' lam[t+1] (A: [T, n, n], q: [T, n])."""
    A, q, qT = (np.ascontiguousarray(a, dtype=np.float64) for a in (A, q, qT))
    st = structure or Structure.of(A, np.zeros((1, A.shape[1], 1)))
    lam = np.empty((A.shape[0] + 1, A.shape[1]))
    costates_into(A, st.dk, st.dj, q, qT, lam)
    return lam
