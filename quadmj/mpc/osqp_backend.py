"""The MPC QP in sparse form (states, inputs and slacks as variables), solved by OSQP.

Variables (named slices of ``Layout``): e_0..e_N [(N+1) n_e] | du_0..du_{N-1} [2N] |
s_1..s_N [N nb]. Rows: e_0 = measured | dynamics e_{k+1} - A e_k - B du_k = 0 | the
input rows S du_k in [v_lo, v_hi] | the soft bounds (two rows per slack, scaled by
kappa = soft_row_scale) | s >= 0.

The QP is built once (scipy CSC with the sparsity pattern of every A_t, B_t), and each
step only updates numbers: ``update(Px=, Ax=, l=, u=)`` for the terminal weight, the
dynamics blocks, the measured state and the shifted bounds, then OSQP's own warm start
from the previous solution (or, with shift_warm_start, the previous solution shifted by
one stage).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from .backend import QPSolution
from .problem import MPCProblem

__all__ = ["Layout", "OSQPBackend"]

INF = np.inf
_DYN = 6  # first source id of the dynamics entries in the constraint matrix


@dataclasses.dataclass(frozen=True)
class Layout:
    """Variable and row slices of the sparse QP (N stages, n_e, 2 inputs, nb soft)."""

    N: int
    ne: int
    nu: int
    nb: int

    def e(self, k: int) -> slice:
        return slice(k * self.ne, (k + 1) * self.ne)

    @property
    def du(self) -> slice:
        start = (self.N + 1) * self.ne
        return slice(start, start + self.N * self.nu)

    @property
    def s(self) -> slice:
        start = self.du.stop
        return slice(start, start + self.N * self.nb)

    @property
    def nvar(self) -> int:
        return self.s.stop

    # rows
    @property
    def r_e0(self) -> slice:
        return slice(0, self.ne)

    @property
    def r_dyn(self) -> slice:
        return slice(self.ne, (self.N + 1) * self.ne)

    @property
    def r_u(self) -> slice:
        start = self.r_dyn.stop
        return slice(start, start + self.N * self.nu)

    @property
    def r_x(self) -> slice:
        start = self.r_u.stop
        return slice(start, start + 2 * self.N * self.nb)

    @property
    def r_s(self) -> slice:
        start = self.r_x.stop
        return slice(start, start + self.N * self.nb)

    @property
    def ncon(self) -> int:
        return self.r_s.stop


class OSQPBackend:
    """The sparse MPC QP, solved by OSQP (``quadmj.mpc.backend.QPBackend``).

    time_limit_ms: OSQP's own time limit (None: none)."""

    name = "osqp"

    def __init__(self, problem: MPCProblem, *, time_limit_ms: float | None = None) -> None:
        import osqp

        self.problem = p = problem
        s = p.settings
        self.layout = Layout(p.N, p.ne, p.nu, p.nb)
        self._build_weights()
        self._build_constraints()
        self._solver = osqp.OSQP()
        options = s.osqp.as_dict()
        if time_limit_ms is not None and np.isfinite(time_limit_ms):
            options["time_limit"] = 1e-3 * time_limit_ms
        self._solver.setup(self.P0, self.q, self.Aqp, self.l0, self.u0, verbose=False, **options)
        self._shift_x, self._shift_y = self._shift_maps()
        self.reset()

    def _build_weights(self) -> None:
        p, L = self.problem, self.layout
        N, ne, nb = p.N, p.ne, p.nb
        blocks = [sp.csc_matrix(p.Q)] * N + [sp.csc_matrix(np.ones((ne, ne)))]
        blocks += [sp.csc_matrix(p.R)] * N
        blocks += [sp.identity(N * nb, format="csc") * p.rho2]
        P = sp.triu(sp.block_diag(blocks, format="csc"), format="csc")
        P.sort_indices()
        cols = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))
        start = L.e(N).start
        term = (cols >= start) & (cols < start + ne)
        self._term_pos = np.flatnonzero(term)
        self._term_rc = (P.indices[term] - start, cols[term] - start)
        self.P0 = P
        self._Px = P.data.copy()
        self._Px[self._term_pos] = p.terminal[N][self._term_rc]
        self.P0.data[:] = self._Px
        self.q = np.zeros(L.nvar)
        self.q[L.s] = p.rho

    def _build_constraints(self) -> None:
        p, L = self.problem, self.layout
        N, ne, nu, nb = p.N, p.ne, p.nu, p.nb
        patA = np.argwhere(np.any(p.A != 0, axis=0))  # the union pattern along the design
        patB = np.argwhere(np.any(p.B != 0, axis=0))
        rows, cols, src = [], [], []
        # src ids: 0 = +1, 1 = -1, 2 = +kappa, 3 = -kappa (the soft-bound rows are scaled
        # by kappa, which speeds OSQP up where they are active), 4 = +1/2, 5 = -1/2 (the
        # rotor rows T du), 6.. = dynamics entries
        const_of = {1.0: 0, -1.0: 1, 0.5: 4, -0.5: 5}
        nA, nB = len(patA), len(patB)
        per_stage = nA + nB
        for i in range(ne):  # e_0 = measured
            rows.append(L.r_e0.start + i), cols.append(L.e(0).start + i), src.append(0)
        for k in range(N):  # e_{k+1} - A e_k - B du_k = 0
            r = L.r_dyn.start + k * ne
            for i in range(ne):
                rows.append(r + i), cols.append(L.e(k + 1).start + i), src.append(0)
            for n_, (i, j) in enumerate(patA):
                rows.append(r + i), cols.append(L.e(k).start + j)
                src.append(_DYN + k * per_stage + n_)
            for n_, (i, j) in enumerate(patB):
                rows.append(r + i), cols.append(L.du.start + k * nu + j)
                src.append(_DYN + k * per_stage + nA + n_)
        for k in range(N):  # input rows S du_k
            for i in range(nu):
                for j in range(nu):
                    if p.S[i, j] != 0:
                        rows.append(L.r_u.start + k * nu + i)
                        cols.append(L.du.start + k * nu + j)
                        src.append(const_of[float(p.S[i, j])])
        for k in range(1, N + 1):  # soft state bounds: dx + s >= lo', dx - s <= hi'
            for b, i in enumerate(p.bounded):
                r = L.r_x.start + 2 * ((k - 1) * nb + b)
                s_col = L.s.start + (k - 1) * nb + b
                rows.append(r), cols.append(L.e(k).start + i), src.append(2)
                rows.append(r), cols.append(s_col), src.append(2)
                rows.append(r + 1), cols.append(L.e(k).start + i), src.append(2)
                rows.append(r + 1), cols.append(s_col), src.append(3)
        for n_ in range(N * nb):  # s >= 0
            rows.append(L.r_s.start + n_), cols.append(L.s.start + n_), src.append(0)
        src = np.array(src)
        # built with ids 1..nnz so that explicit zeros survive and each entry is traceable
        ids = np.arange(1, len(src) + 1, dtype=float)
        M = sp.csc_matrix((ids, (rows, cols)), shape=(L.ncon, L.nvar))
        M.sort_indices()
        slot_src = src[M.data.astype(int) - 1]  # for each CSC slot, the entry it holds
        kappa = p.settings.soft_row_scale
        const = np.array([1.0, -1.0, kappa, -kappa, 0.5, -0.5, 0.0])
        self._Ax = const[np.minimum(slot_src, _DYN)]
        self._dyn_slots = np.flatnonzero(slot_src >= _DYN)
        self._dyn_src = slot_src[self._dyn_slots] - _DYN
        A_vals = -p.A[:, patA[:, 0], patA[:, 1]]  # [steps, per_stage], entries -A, -B
        B_vals = -p.B[:, patB[:, 0], patB[:, 1]]
        self._dyn_vals = np.ascontiguousarray(np.hstack([A_vals, B_vals]))
        self.Aqp = M
        self._fill_Ax(0)
        self.Aqp.data[:] = self._Ax
        self.l0 = np.zeros(L.ncon)
        self.u0 = np.zeros(L.ncon)
        self.u0[L.r_s] = INF
        self._fill_bounds(0, np.zeros(ne))

    def _fill_Ax(self, t: int) -> None:
        vals = self._dyn_vals[t : t + self.problem.N].ravel()
        self._Ax[self._dyn_slots] = vals[self._dyn_src]

    def _fill_bounds(self, t: int, e0: np.ndarray) -> None:
        p, L = self.problem, self.layout
        N = p.N
        l, u = self.l0, self.u0
        l[L.r_e0] = u[L.r_e0] = e0
        l[L.r_u] = p.v_lo[t : t + N].ravel()
        u[L.r_u] = p.v_hi[t : t + N].ravel()
        kappa = p.settings.soft_row_scale
        rx = L.r_x
        l[rx.start : rx.stop : 2] = kappa * p.dx_lo[t + 1 : t + N + 1].ravel()
        u[rx.start : rx.stop : 2] = INF
        l[rx.start + 1 : rx.stop : 2] = -INF
        u[rx.start + 1 : rx.stop : 2] = kappa * p.dx_hi[t + 1 : t + N + 1].ravel()

    def _shift_maps(self):
        """Index maps for warm-starting from the previous solution shifted by one stage."""
        p, L = self.problem, self.layout
        N, ne, nu, nb = p.N, p.ne, p.nu, p.nb
        x_idx = np.arange(L.nvar)
        for k in range(N + 1):  # e_k <- e_{k+1} (e_N <- e_N)
            x_idx[L.e(k)] = np.arange(L.e(min(k + 1, N)).start, L.e(min(k + 1, N)).stop)
        for k in range(N):
            src = min(k + 1, N - 1)
            x_idx[L.du.start + k * nu : L.du.start + (k + 1) * nu] = (
                L.du.start + src * nu + np.arange(nu)
            )
            x_idx[L.s.start + k * nb : L.s.start + (k + 1) * nb] = (
                L.s.start + src * nb + np.arange(nb)
            )
        y_idx = np.arange(L.ncon)
        for k in range(N):
            src = min(k + 1, N - 1)
            for r, width in ((L.r_dyn, ne), (L.r_u, nu), (L.r_x, 2 * nb), (L.r_s, nb)):
                y_idx[r.start + k * width : r.start + (k + 1) * width] = (
                    r.start + src * width + np.arange(width)
                )
        return x_idx, y_idx

    # -- the interface --------------------------------------------------------------
    def reset(self) -> None:
        self._prev = None
        self._solver.warm_start(x=np.zeros(self.layout.nvar), y=np.zeros(self.layout.ncon))

    def update(self, t: int, e0: np.ndarray) -> None:
        self._Px[self._term_pos] = self.problem.terminal[t + self.problem.N][self._term_rc]
        self._fill_Ax(t)
        self._fill_bounds(t, e0)
        self._solver.update(Px=self._Px, Ax=self._Ax, l=self.l0, u=self.u0)
        if self._prev is not None and self.problem.settings.shift_warm_start:
            x_prev, y_prev = self._prev
            self._solver.warm_start(x=x_prev[self._shift_x], y=y_prev[self._shift_y])

    def solve(self) -> QPSolution:
        res = self._solver.solve(raise_error=False)
        L, p = self.layout, self.problem
        ok = res.info.status_val in (1, 2) and bool(np.all(np.isfinite(res.x)))
        if ok:
            self._prev = (res.x.copy(), res.y.copy())
            du = res.x[L.du].reshape(p.N, p.nu).copy()
            slack = float(np.max(res.x[L.s], initial=0.0))
        else:
            self._prev = None
            du = np.full((p.N, p.nu), np.nan)
            slack = float("nan")
        return QPSolution(
            ok=ok,
            status=res.info.status,
            du=du,
            slack_max=slack,
            iterations=int(res.info.iter),
            solve_time_ms=1e3 * res.info.solve_time,
        )
