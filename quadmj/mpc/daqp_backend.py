"""The MPC QP condensed to the inputs (``quadmj.mpc.condense``), solved by DAQP.

Variables (``Layout``): V = [v_0; ...; v_{N-1}] [2N], v_k = S du_k, so the hard input
bounds are DAQP's simple bounds (the first 2N constraints). The soft state bounds are
DAQP's general constraints: the rows (k, b) of G V + G0 e_0 in [dx_lo, dx_hi] whose G row
is not structurally zero (with Euler steps the bounded positions and angles of e_1 do
not depend on v_0: those rows are constants of the QP, left out, and only enter the
reported slack). DAQP's soft constraints (sense 8) relax them with a slack of cost
w s + s^2 / (2 rho_s), per-row weights that DAQP takes in the units of the rows as given
(it rescales them with its own row normalization), as it takes its primal tolerance. So
each row is divided by a scale c near its norm n (1 if n <= 1e-12), with the weights w =
rho c, rho_s = 1 / (rho2 c^2): the same exact L1 penalty rho s + rho2 s^2 / 2 on the slack
s in state units as the sparse QP. Rows must stay near unit norm: in state units some
have norms ~1e-3 (a 1e-6 tolerance there let the plan drift 1e-3 N from the exact one),
and a few pass through 0 where the load's swing decouples from the thrust (DAQP drops a
row whose squared norm in its own space is below zero_tol). But setting weights refactors
DAQP's working set once more whenever a soft bound is active, so c is kept from step to
step and only a row whose norm left [c / RESCALE, c RESCALE] gets c = n (and the weights
are set again): with RESCALE = 4, 284 of task 2's 3000 steps rescale a row (mostly the
rows passing through 0), the others keep their weights.

Each step: the structured condensing recursion (t -> t+1); with unconstrained_check
(default, tracking weights), the LQR law rolled out over the horizon, which is the QP's
unconstrained optimum: if it meets every bound (zero slack) it is the solution and
DAQP is not called; else DAQP's ``update`` of H, f, the rows and their bounds, and a
solve from the previous working set (DAQP keeps it across updates). Exit flags 1
(optimal) and 2 (optimal with soft constraints relaxed) are solutions; anything else is a
failure reported by its name.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from .backend import QPSolution
from .condense import Condenser
from .problem import MPCProblem

__all__ = ["CondensedQP", "DAQPBackend", "Layout"]

SOFT = 8  # DAQP's sense flag of a soft constraint
RESCALE = 4.0  # a soft row is rescaled when its norm leaves [c / RESCALE, c RESCALE]
EXIT_FLAGS = {
    1: "solved",
    3: "solved (unconstrained optimum feasible)",
    2: "solved (soft bounds relaxed)",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "initial working set overdetermined",
    -7: "time limit",
}


@dataclasses.dataclass(frozen=True)
class Layout:
    """The condensed QP's layout: v_k = V[v(k)], constraint rows: the 2N simple bounds,
    then the kept soft rows (``rows``: their indices (k-1) nb + b in G)."""

    N: int
    nu: int
    rows: np.ndarray

    def v(self, k: int) -> slice:
        return slice(k * self.nu, (k + 1) * self.nu)

    @property
    def nv(self) -> int:
        return self.N * self.nu

    @property
    def simple(self) -> slice:
        return slice(0, self.nv)

    @property
    def soft(self) -> slice:
        return slice(self.nv, self.nv + len(self.rows))


@dataclasses.dataclass(frozen=True)
class CondensedQP:
    """The condensed QP of one step, explicitly (for other solvers and benchmarks):

      min 1/2 V' H V + f' V + rho 1's + 1/2 rho2 |s|^2
      s.t. v_lo <= V <= v_hi,  lo - s <= G V <= hi + s,  s >= 0

    H [2N, 2N], f [2N], v_lo, v_hi [2N], G [m, 2N] (the kept soft rows, in state units),
    lo, hi [m]; du_k = S^-1 v_k."""

    H: np.ndarray
    f: np.ndarray
    v_lo: np.ndarray
    v_hi: np.ndarray
    G: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    rho: float
    rho2: float


def _structural_rows(problem: MPCProblem) -> np.ndarray:
    """Rows of G that are nonzero for some step: from the union sparsity of A and B."""
    p = problem
    patA = np.any(p.A != 0, axis=0)
    patB = np.any(p.B != 0, axis=0) @ (p.S_inv != 0) > 0  # pattern of B S^-1
    reach = patB.copy()  # pattern of Gam_{k, k-1}; any column block j reaches e_k by A^(k-1-j)
    rows = []
    acc = np.zeros(p.ne, dtype=bool)
    for k in range(1, p.N + 1):
        acc = acc | np.any(reach, axis=1)  # states touched by some v_j, j < k
        rows += [(k - 1) * p.nb + b for b, i in enumerate(p.bounded) if acc[i]]
        reach = (patA.astype(int) @ reach.astype(int)) > 0
    return np.array(rows, dtype=int)


class DAQPBackend:
    """The condensed MPC QP, solved by DAQP (``quadmj.mpc.backend.QPBackend``).

    time_limit_ms: DAQP's own time limit (None: none)."""

    name = "daqp"

    def __init__(self, problem: MPCProblem, *, time_limit_ms: float | None = None) -> None:
        self.problem = p = problem
        self.settings = p.settings.daqp
        self.condenser = Condenser(p.A, p.B, p.S_inv, p.Q, p.R, p.terminal, p.bounded, p.N)
        self.layout = Layout(p.N, p.nu, _structural_rows(p))
        self.time_limit_ms = time_limit_ms
        # the LQR rollout is the unconstrained optimum only with the LQR's own cost-to-go
        self._check = (
            self.settings.unconstrained_check
            and p.settings.weights == "tracking"
            and p.settings.terminal_scale == 1.0
        )
        self._K = np.ascontiguousarray(p.design.K)
        self._bounded = np.ascontiguousarray(p.bounded)
        self._du = np.zeros((p.N, p.nu))
        self._free = None
        L = self.layout
        self._sense = np.zeros(L.soft.stop, dtype=np.int32)
        self._sense[L.soft] = SOFT
        self._lo = np.zeros(L.soft.stop)
        self._hi = np.zeros(L.soft.stop)
        self._rq = np.ones(L.soft.stop)  # reciprocal quadratic soft weights (DAQP's rho)
        self._w = np.zeros(L.soft.stop)  # linear soft weights (DAQP's w)
        self._model = None
        self.condenser.at(0)
        self._scale = np.ones(len(L.rows))  # the rows' scales c, set at the first _load
        self._update_daqp(0, np.zeros(p.ne))  # DAQP's setup, once,
        self._t, self._free = 0, None
        DAQPBackend.solve(self)  # and one solve: every compiled kernel is loaded before a run
        self.reset()

    def reset(self) -> None:
        """Forget the working set: the next DAQP solve starts from an empty one; the
        condensing is moved to step 0 here, so a run's first step does not rebuild it."""
        self._cold = True
        self.condenser.at(0)

    def update(self, t: int, e0: np.ndarray) -> None:
        p = self.problem
        self.condenser.at(t)
        self._t = t
        self._free = None
        if self._check:
            du = self._du
            if _lqr_plan(
                p.A, p.B, self._K, t, e0, self._bounded, p.S, p.v_lo, p.v_hi, p.dx_lo, p.dx_hi, du
            ):
                self._free = du.copy()
                return
        self._update_daqp(t, e0)

    def condensed_qp(self, t: int, e0: np.ndarray) -> CondensedQP:
        """The condensed QP of step t for the error e0 (moves the condensing to step t)."""
        p, L, c = self.problem, self.layout, self.condenser
        N, nb = p.N, p.nb
        c.at(t)
        f, ebar_b = c.linear_terms(e0)
        G = c.Gam[:, p.bounded, :].reshape(N * nb, L.nv)[L.rows]
        off = ebar_b.ravel()
        return CondensedQP(
            H=c.H.copy(),
            f=f,
            v_lo=p.v_lo[t : t + N].ravel().copy(),
            v_hi=p.v_hi[t : t + N].ravel().copy(),
            G=G,
            lo=(p.dx_lo[t + 1 : t + N + 1].ravel() - off)[L.rows],
            hi=(p.dx_hi[t + 1 : t + N + 1].ravel() - off)[L.rows],
            rho=p.rho,
            rho2=p.rho2,
        )

    def _update_daqp(self, t: int, e0: np.ndarray) -> None:
        f, ebar_b = self.condenser.linear_terms(e0)
        self._load(t, self.condenser.H, self.condenser.Gam, f, ebar_b)

    def _load(self, t: int, H: np.ndarray, Gam: np.ndarray, f: np.ndarray, ebar_b) -> None:
        """Give DAQP the condensed QP of step t: H, Gam [N, n_e, 2N], f, and the free
        response of the bounded states ebar_b [N, nb]."""
        p, L = self.problem, self.layout
        self._Gam = Gam
        self._offset = ebar_b  # the free response of the bounded states, [N, nb]
        G = np.empty((len(L.rows), L.nv))
        lo, hi = self._lo, self._hi
        rescaled = _fill_rows(
            Gam, self._bounded, L.rows, self._scale, RESCALE, t, p.v_lo, p.v_hi, p.dx_lo,
            p.dx_hi, ebar_b, G, lo, hi,
        )  # fmt: skip
        rescaled = rescaled or self._model is None  # the first load sets the weights
        if rescaled:
            c = self._scale
            self._rq[L.soft] = 1.0 / (p.rho2 * c * c) if p.rho2 > 0 else 1e30
            self._w[L.soft] = p.rho * c
        H = H.copy()
        self._keep = (H, f, G)  # the arrays DAQP was given stay alive until the next update
        if self._model is None:
            import daqp

            self._model = daqp.Model()
            self._model.setup(H, f, G, hi, lo, self._sense)
            settings = self.settings.as_dict()
            if self.time_limit_ms is not None and np.isfinite(self.time_limit_ms):
                settings["time_limit"] = 1e-3 * self.time_limit_ms
            self._model.settings = settings
        else:
            rows = G if len(L.rows) else None  # (DAQP's update rejects an empty A)
            if self._cold or not self.settings.warm_start:  # an empty working set
                self._model.update(H=H, f=f, A=rows, bupper=hi, blower=lo, sense=self._sense)
            else:  # DAQP keeps the previous working set
                self._model.update(H=H, f=f, A=rows, bupper=hi, blower=lo)
        if rescaled:
            self._model.soft_weights(rho_l=self._rq, rho_u=self._rq, w_l=self._w, w_u=self._w)
        self._cold = False

    def solve(self) -> QPSolution:
        p = self.problem
        if self._free is not None:
            return QPSolution(True, EXIT_FLAGS[3], self._free, 0.0, 0, 0.0)
        V, _, flag, info = self._model.solve()
        ok = flag in (1, 2) and bool(np.all(np.isfinite(V)))
        if ok:
            du = np.empty((p.N, p.nu))
            slack = _plan_slack(
                V, p.S_inv, self._Gam, self._bounded, self._offset, p.dx_lo, p.dx_hi, self._t, du
            )
        else:
            du = np.full((p.N, p.nu), np.nan)
            slack = float("nan")
        return QPSolution(
            ok=ok,
            status=EXIT_FLAGS.get(int(flag), f"exit flag {int(flag)}"),
            du=du,
            slack_max=max(slack, 0.0) if ok else slack,
            iterations=int(info["iterations"]),
            solve_time_ms=1e3 * float(info["solve_time"]),
        )


@numba.njit(cache=True)
def _lqr_plan(A, B, K, t, e0, bounded, S, v_lo, v_hi, dx_lo, dx_hi, du):  # pragma: no cover
    """The LQR law rolled out from e0 at step t into du [N, nu]; True if the plan meets
    every bound: S du_k in [v_lo, v_hi]_{t+k}, the bounded states of e_{k+1} in
    [dx_lo, dx_hi]_{t+k+1} (then it is the QP's solution, with zero slack)."""
    N, nu = du.shape
    ne = e0.shape[0]
    e = e0.copy()
    nxt = np.empty(ne)
    feasible = True
    for k in range(N):
        Kk, Ak, Bk = K[t + k], A[t + k], B[t + k]
        for i in range(nu):
            acc = 0.0
            for j in range(ne):
                acc += Kk[i, j] * e[j]
            du[k, i] = acc
        for i in range(nu):
            v = 0.0
            for j in range(nu):
                v += S[i, j] * du[k, j]
            if v < v_lo[t + k, i] or v > v_hi[t + k, i]:
                feasible = False
        for i in range(ne):
            acc = 0.0
            for j in range(ne):
                acc += Ak[i, j] * e[j]
            for j in range(nu):
                acc += Bk[i, j] * du[k, j]
            nxt[i] = acc
        for i in range(ne):
            e[i] = nxt[i]
        for b in range(bounded.shape[0]):
            x = e[bounded[b]]
            if x < dx_lo[t + k + 1, b] or x > dx_hi[t + k + 1, b]:
                feasible = False
    return feasible


@numba.njit(cache=True)
def _fill_rows(
    Gam, bounded, rows, scale, band, t, v_lo, v_hi, dx_lo, dx_hi, ebar_b, G, lo, hi
):  # pragma: no cover
    """DAQP's constraints of step t, in place: the simple bounds v_lo, v_hi [steps, nu]
    of v_0..v_{N-1} in lo, hi [:2N]; each kept soft row r (index (k-1) nb + b of the
    bounded states of e_1..e_N) divided by its scale c = scale[r]: G[r] =
    Gam[k-1, bounded[b]] / c, bounds (dx_lo, dx_hi [steps+1, nb] at t+k less the free
    response ebar_b [N, nb]) / c. A row whose norm n (1 if <= 1e-12) is outside
    [c / band, c band] first gets scale[r] = n. Returns True if a scale changed."""
    N, ne, nv = Gam.shape
    nu = v_lo.shape[1]
    nb = bounded.shape[0]
    for k in range(N):
        for i in range(nu):
            lo[k * nu + i] = v_lo[t + k, i]
            hi[k * nu + i] = v_hi[t + k, i]
    rescaled = False
    for r in range(rows.shape[0]):
        k, b = divmod(rows[r], nb)
        s = bounded[b]
        acc = 0.0
        for j in range(nv):
            acc += Gam[k, s, j] * Gam[k, s, j]
        n = np.sqrt(acc) if acc > 1e-24 else 1.0
        c = scale[r]
        if n > band * c or n * band < c:
            c = scale[r] = n
            rescaled = True
        for j in range(nv):
            G[r, j] = Gam[k, s, j] / c
        lo[nv + r] = (dx_lo[t + 1 + k, b] - ebar_b[k, b]) / c
        hi[nv + r] = (dx_hi[t + 1 + k, b] - ebar_b[k, b]) / c
    return rescaled


@numba.njit(cache=True)
def _plan_slack(V, S_inv, Gam, bounded, ebar_b, dx_lo, dx_hi, t, du):  # pragma: no cover
    """The plan du [N, nu] (du_k = S^-1 v_k) from DAQP's V [2N], in place, and the
    largest soft-bound violation of the predicted bounded states (0 if none)."""
    N, ne, nv = Gam.shape
    nu = du.shape[1]
    for k in range(N):
        for i in range(nu):
            acc = 0.0
            for j in range(nu):
                acc += S_inv[i, j] * V[k * nu + j]
            du[k, i] = acc
    slack = 0.0
    for k in range(N):
        for b in range(bounded.shape[0]):
            s = bounded[b]
            pred = ebar_b[k, b]
            for j in range(nv):
                pred += Gam[k, s, j] * V[j]
            slack = max(slack, dx_lo[t + 1 + k, b] - pred, pred - dx_hi[t + 1 + k, b])
    return slack
