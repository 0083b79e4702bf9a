"""The MPC QP condensed to the inputs, precomputed along the optimal trajectory.

Notation (one step t, horizon N, error state e [n_e], input variables v_k [2]): the
QP's variables are V = [v_0; ...; v_{N-1}] [2N], v_k = S du_k (S = T, the rotor map, for
rotor bounds; S = I for the report's bounds), so the hard input bounds are boxes on V.
With A_k = A_{t+k}, B~_k = B_{t+k} S^-1 and the predicted errors

  e_k = Phi_k e_0 + sum_{j<k} Gam_{kj} v_j,   Phi_0 = I, Phi_k = A_{k-1} Phi_{k-1},
  Gam_{k,k-1} = B~_{k-1},  Gam_{kj} = A_{k-1} Gam_{k-1,j}  (j < k-1),

the cost sum_{k<N} 1/2 e_k' Q e_k + 1/2 du_k' R du_k + 1/2 e_N' P_{t+N} e_N is, up to a
constant, 1/2 V' H V + (F e_0)' V with

  H = blkdiag(R~) + sum_{k=1}^{N} Gam_k' W_k Gam_k,   F = sum_k Gam_k' W_k Phi_k,
  R~ = S^-T R S^-1,  W_k = Q (k < N), P_{t+N} (k = N),

and the bounded states of e_1..e_N are G V + G0 e_0 (G = C Gam, G0 = C Phi, C picks the
bounded states). None of H, F, G, G0 depends on the measured error, only on the step t
(the linearization along the optimal trajectory).

Two ways to get them, both measured in ``benchmarks/bench_mpc.py``:

* ``condense``: every t at once, batched over t with BLAS (precomputed; 48 kB per step,
  ~140 MB and seconds for the 30 s task at N = 20: too much to be the default).
* ``Condenser`` (default): a structured recursion from step t to t+1. The blocks of
  Gam_t only shift (Gam_{t+1}(k, j) = Gam_t(k+1, j+1)) but for a new last block row
  L' = A_{t+N} U + [0 .. B~_{t+N}] (U = the old last row shifted by one block), and

    H_{t+1} = shift(H_t) + U' (Q - P_{t+N}) U + L'' P_{t+N+1} L' + blkdiag(0, .., R~),

  a rank-2 n_e update in O(N^2 n_e) per step; the e_0 terms are computed from the free
  response e~_k = A_{t+k-1} e~_{k-1} (f = sum_k Gam_k' W_k e~_k, the bounded rows of
  e~_k), so F and G0 are never formed. A jump in t (not t+1) rebuilds from scratch.

``condense_plain`` is the same thing in plain loops over one step (the reference the
tests compare against).
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

__all__ = ["Condensed", "Condenser", "condense", "condense_plain", "free_response"]


@dataclasses.dataclass(frozen=True)
class Condensed:
    """Condensed QP data for the steps t = 0..nt-1: H [nt, 2N, 2N], F [nt, 2N, n_e],
    G [nt, N nb, 2N], G0 [nt, N nb, n_e]; the rows of G are (k, bounded state b) for
    k = 1..N in that order (row (k-1) nb + b)."""

    H: np.ndarray
    F: np.ndarray
    G: np.ndarray
    G0: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.H.nbytes + self.F.nbytes + self.G.nbytes + self.G0.nbytes


def condense(A, B, S_inv, Q, R, terminal, bounded, N: int, nt: int) -> Condensed:
    """Condense for the steps t = 0..nt-1 (needs A, B [>= nt+N-1, n_e, .], terminal
    [>= nt+N, n_e, n_e]); batched over t, a loop over the N stages."""
    ne, nu = A.shape[1], S_inv.shape[0]
    nb = len(bounded)
    nv = N * nu
    Bt = B @ S_inv  # [T, n_e, nu]
    Rt = S_inv.T @ R @ S_inv
    H = np.zeros((nt, nv, nv))
    for k in range(N):
        H[:, k * nu : (k + 1) * nu, k * nu : (k + 1) * nu] = Rt
    F = np.zeros((nt, nv, ne))
    G = np.zeros((nt, N * nb, nv))
    G0 = np.zeros((nt, N * nb, ne))
    Gam = np.zeros((nt, ne, nv))
    Phi = np.broadcast_to(np.eye(ne), (nt, ne, ne)).copy()
    for k in range(1, N + 1):
        Ak = A[k - 1 : k - 1 + nt]  # A_{t+k-1} for every t
        Gam[:, :, : (k - 1) * nu] = Ak @ Gam[:, :, : (k - 1) * nu]
        Gam[:, :, (k - 1) * nu : k * nu] = Bt[k - 1 : k - 1 + nt]
        Phi = Ak @ Phi
        W = terminal[N : N + nt] if k == N else Q
        cols = k * nu  # Gam_{kj} = 0 for j >= k
        WG = W @ Gam[:, :, :cols]
        H[:, :cols, :cols] += np.swapaxes(Gam[:, :, :cols], 1, 2) @ WG
        F[:, :cols] += np.swapaxes(WG, 1, 2) @ Phi
        G[:, (k - 1) * nb : k * nb, :cols] = Gam[:, bounded, :cols]
        G0[:, (k - 1) * nb : k * nb] = Phi[:, bounded]
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    return Condensed(H=H, F=F, G=G, G0=G0)


def condense_plain(A, B, S_inv, Q, R, terminal, bounded, N: int, t: int):
    """(H, F, G, G0) of step t by explicit products (the slow reference)."""
    ne, nu = A.shape[1], S_inv.shape[0]
    Gam = np.zeros((N + 1, ne, N * nu))  # Gam[k][:, j] blocks
    Phi = np.zeros((N + 1, ne, ne))
    for k in range(N + 1):
        Phi[k] = np.eye(ne)
        for i in range(k):
            Phi[k] = A[t + i] @ Phi[k]
        for j in range(k):
            M = B[t + j] @ S_inv
            for i in range(j + 1, k):
                M = A[t + i] @ M
            Gam[k][:, j * nu : (j + 1) * nu] = M
    Rt = S_inv.T @ R @ S_inv
    H = np.kron(np.eye(N), Rt)
    F = np.zeros((N * nu, ne))
    for k in range(1, N + 1):
        W = terminal[t + N] if k == N else Q
        H += Gam[k].T @ W @ Gam[k]
        F += Gam[k].T @ W @ Phi[k]
    G = np.concatenate([Gam[k][bounded] for k in range(1, N + 1)])
    G0 = np.concatenate([Phi[k][bounded] for k in range(1, N + 1)])
    return H, F, G, G0


@numba.njit(cache=True)
def free_response(A, t, e0, out):  # pragma: no cover - compiled
    """out[k-1] = A_{t+k-1} ... A_t e0 for k = 1..N (out [N, n_e]), in place."""
    N, ne = out.shape
    prev = e0.copy()
    for k in range(N):
        Ak = A[t + k]
        for i in range(ne):
            acc = 0.0
            for j in range(ne):
                acc += Ak[i, j] * prev[j]
            out[k, i] = acc
        for i in range(ne):
            prev[i] = out[k, i]


class Condenser:
    """H_t and Gam_t by the structured recursion (module docstring), and the e_0 terms.

    A [steps, n_e, n_e], B [steps, n_e, nu], S_inv [nu, nu], Q, R, terminal
    [steps+1, n_e, n_e], bounded [nb], N. After ``at(t)``: H [2N, 2N], Gam [N, n_e, 2N]
    (Gam[k-1] = the block row of e_k)."""

    def __init__(self, A, B, S_inv, Q, R, terminal, bounded, N: int) -> None:
        self.A = np.ascontiguousarray(A)
        self.Bt = np.ascontiguousarray(B @ S_inv)
        self.S_inv, self.Q, self.terminal = S_inv, Q, terminal
        self.Rt = S_inv.T @ R @ S_inv
        self.bounded = np.asarray(bounded)
        self.N, self.ne, self.nu = N, A.shape[1], S_inv.shape[0]
        self.nv = N * self.nu
        self.H = np.zeros((self.nv, self.nv))
        self.Gam = np.zeros((N, self.ne, self.nv))
        self._U = np.zeros((self.ne, self.nv))
        self._ebar = np.zeros((N, self.ne))
        self._QW = np.zeros((N, self.ne))
        self.t: int | None = None

    def at(self, t: int) -> None:
        """Make H, Gam those of step t (the recursion from t-1, else a rebuild)."""
        if t == self.t:
            return
        if self.t is not None and t == self.t + 1:
            self._step()
        else:
            self._rebuild(t)
        self.t = t

    def _rebuild(self, t: int) -> None:
        _rebuild(self.Gam, self.H, self.A, self.Bt, self.Q, self.terminal[t + self.N], self.Rt, t)

    def _step(self) -> None:
        """From step t to t+1 (t = self.t)."""
        E = self.t + self.N
        _shift_step(
            self.Gam,
            self.H,
            self._U,
            self.A[E],
            self.Bt[E],
            self.Q - self.terminal[E],
            self.terminal[E + 1],
            self.Rt,
        )

    def linear_terms(self, e0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f [2N], the bounded rows of e~_1..e~_N [N, nb]) for the error e0 at step t."""
        f = np.empty(self.nv)
        _linear_terms(
            self.A,
            self.Gam,
            self.Q,
            self.terminal[self.t + self.N],
            self.t,
            e0,
            self._ebar,
            self._QW,
            f,
        )
        return f, self._ebar[:, self.bounded]


@numba.njit(cache=True)
def _symmetrize(H):  # pragma: no cover - compiled
    """H [n, n] := (H + H') / 2, in place."""
    n = H.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            h = 0.5 * (H[i, j] + H[j, i])
            H[i, j] = h
            H[j, i] = h


@numba.njit(cache=True)
def _rebuild(Gam, H, A, Bt, Q, P_N, Rt, t):  # pragma: no cover - compiled
    """In place: Gam, H of step t from scratch (``Condenser``); P_N = P_{t+N}.
    Gam_{k,k-1} = B~_{t+k-1}, Gam_{kj} = A_{t+k-1} Gam_{k-1,j}; H = blkdiag(R~) +
    sum_k Gam_k' W_k Gam_k, symmetrized."""
    N, ne, nv = Gam.shape
    nu = Rt.shape[0]
    Gam[:] = 0.0
    H[:] = 0.0
    for k in range(N):
        for i in range(nu):
            for j in range(nu):
                H[k * nu + i, k * nu + j] = Rt[i, j]
    WG = np.empty((ne, nv))
    for k in range(N):  # the block row of e_{k+1}
        if k > 0:
            Ak = A[t + k]
            for i in range(ne):
                for j in range(k * nu):
                    acc = 0.0
                    for m in range(ne):
                        acc += Ak[i, m] * Gam[k - 1, m, j]
                    Gam[k, i, j] = acc
        for i in range(ne):
            for j in range(nu):
                Gam[k, i, k * nu + j] = Bt[t + k, i, j]
        W = P_N if k == N - 1 else Q
        cols = (k + 1) * nu  # Gam_{k+1, j} = 0 for j > k
        for i in range(ne):
            for j in range(cols):
                acc = 0.0
                for m in range(ne):
                    acc += W[i, m] * Gam[k, m, j]
                WG[i, j] = acc
        for i in range(cols):
            for j in range(cols):
                acc = 0.0
                for m in range(ne):
                    acc += Gam[k, m, i] * WG[m, j]
                H[i, j] += acc
    _symmetrize(H)


@numba.njit(cache=True)
def _shift_step(Gam, H, U, A_E, Bt_E, D, P_E1, Rt):  # pragma: no cover - compiled
    """In place: Gam, H of step t -> t+1 (``Condenser``); D = Q - P_{t+N}."""
    N, ne, nv = Gam.shape
    nu = Rt.shape[0]
    for i in range(ne):
        for j in range(nv - nu):
            U[i, j] = Gam[N - 1, i, nu + j]
        for j in range(nv - nu, nv):
            U[i, j] = 0.0
    L = np.dot(A_E, U)
    for i in range(ne):
        for j in range(nu):
            L[i, nv - nu + j] = Bt_E[i, j]
    for k in range(N - 1):
        for i in range(ne):
            for j in range(nv - nu):
                Gam[k, i, j] = Gam[k + 1, i, nu + j]
            for j in range(nv - nu, nv):
                Gam[k, i, j] = 0.0
    for i in range(ne):
        for j in range(nv):
            Gam[N - 1, i, j] = L[i, j]
    for i in range(nv - nu):
        for j in range(nv - nu):
            H[i, j] = H[i + nu, j + nu]
    for i in range(nv):
        for j in range(nv - nu, nv):
            H[i, j] = 0.0
            H[j, i] = 0.0
    DU = np.dot(D, U)
    PL = np.dot(P_E1, L)
    Ut = np.ascontiguousarray(U.T)
    Lt = np.ascontiguousarray(L.T)
    H += np.dot(Ut, DU) + np.dot(Lt, PL)
    for i in range(nu):
        for j in range(nu):
            H[nv - nu + i, nv - nu + j] += Rt[i, j]
    _symmetrize(H)


@numba.njit(cache=True)
def _linear_terms(A, Gam, Q, P_N, t, e0, ebar, W, f):  # pragma: no cover - compiled
    """f = sum_k Gam_k' W_k e~_k, with the free response e~ written to ebar."""
    N, ne, nv = Gam.shape
    free_response(A, t, e0, ebar)
    for k in range(N):
        Wk = P_N if k == N - 1 else Q
        for i in range(ne):
            acc = 0.0
            for j in range(ne):
                acc += Wk[i, j] * ebar[k, j]
            W[k, i] = acc
    for j in range(nv):
        f[j] = 0.0
    for k in range(N):
        for i in range(ne):
            w = W[k, i]
            for j in range(nv):
                f[j] += Gam[k, i, j] * w
