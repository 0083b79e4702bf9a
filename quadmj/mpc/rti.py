"""Real-time-iteration style MPC: the QP linearized about the previous predicted
trajectory instead of the optimal one (``MPCSettings.relinearize``, DAQP back end).

At step t, the last plan (du, and the predicted errors e_1..e_N it implies) is shifted
by one stage to give the linearization point x~_k = x*_{t+k} + e~_k, u~_k = u*_{t+k} +
du~_k (k = 0..N-1; the last input repeated). The Euler model is linearized there:

  e_{k+1} = A~_k e_k + B~_k du_k + c_k,   c_k = F(x~_k, u~_k) - x*_{t+k+1} - A~_k e~_k - B~_k du~_k

(A~, B~ the Jacobians of F at (x~_k, u~_k), the integral rows unchanged), one Gauss-Newton
(SQP) step per control step, as acados' RTI does. Cost, bounds and the terminal weight
P_{t+N} are those of the standard MPC. On the optimal trajectory itself (e~ = 0, du~ = 0)
c = 0 and the QP is the standard one. The condensing is rebuilt every step (the
linearization changes with the plan), so a step costs more than the standard MPC's.
"""

from __future__ import annotations

import numpy as np

from quadmj import model as qm
from quadmj.discrete import EulerQuadrotor

from .backend import QPSolution
from .condense import Condenser
from .daqp_backend import DAQPBackend
from .problem import MPCProblem

__all__ = ["RTIBackend"]


class RTIBackend(DAQPBackend):
    """The DAQP back end on the QP re-linearized about the previous prediction."""

    name = "daqp-rti"

    def __init__(self, problem: MPCProblem, *, time_limit_ms: float | None = None) -> None:
        super().__init__(problem, time_limit_ms=time_limit_ms)
        d = problem.design
        self._check = False  # the LQR plan is not this QP's unconstrained optimum
        self._model_f = EulerQuadrotor(d.params, dt=d.dt)
        self._p = d.params.as_array()

    def reset(self) -> None:
        super().reset()
        self._last = None  # (t, du [N, 2], predicted errors [N+1, n_e]) of the last solve

    def linearization(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """The shifted previous plan at step t: e~ [N, n_e], du~ [N, 2] (zeros without
        a plan from step t-1)."""
        p = self.problem
        N, ne = p.N, p.ne
        if self._last is None or self._last[0] != t - 1:
            return np.zeros((N, ne)), np.zeros((N, p.nu))
        _, du, E = self._last
        return E[1 : N + 1].copy(), np.vstack([du[1:], du[-1:]])

    def update(self, t: int, e0: np.ndarray) -> None:
        p, d = self.problem, self.problem.design
        N, ne = p.N, p.ne
        self._t = t
        self._free = None
        eb, dub = self.linearization(t)
        xs = d.x_ref[t : t + N + 1]
        X = xs[:N] + eb[:, : qm.NX]
        U = d.u_ref[t : t + N] + dub
        A8, B8 = self._model_f.linearize(X, U)
        A = p.A[t : t + N].copy()  # the integral rows stay as designed
        B = p.B[t : t + N].copy()
        A[:, : qm.NX, : qm.NX] = A8
        B[:, : qm.NX] = B8
        c = np.zeros((N, ne))
        out = np.empty(qm.NX)
        for k in range(N):
            qm.step_into(X[k], U[k], self._p, d.dt, out)
            c[k, : qm.NX] = out - xs[k + 1] - A8[k] @ eb[k, : qm.NX] - B8[k] @ dub[k]
        cond = Condenser(A, B, p.S_inv, p.Q, p.R, p.terminal[t : t + N + 1], p.bounded, N)
        cond.at(0)
        free = np.empty((N, ne))  # the free response with the affine terms
        e = e0
        for k in range(N):
            e = A[k] @ e + c[k]
            free[k] = e
        W = free @ p.Q.T
        W[-1] = p.terminal[t + N] @ free[-1]
        f = cond.Gam.reshape(N * ne, -1).T @ W.ravel()
        self._free_resp = free
        self._load(t, cond.H, cond.Gam, f, free[:, p.bounded])

    def solve(self) -> QPSolution:
        sol = super().solve()
        if sol.ok:
            p = self.problem
            V = (sol.du @ p.S.T).ravel()
            E = np.zeros((p.N + 1, p.ne))
            E[1:] = self._free_resp + np.einsum("kij,j->ki", self._Gam, V)
            self._last = (self._t, sol.du, E)
        else:
            self._last = None
        return sol
