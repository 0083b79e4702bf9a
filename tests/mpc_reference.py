"""An independent reference for the MPC QP: built plainly from its definition (loops over
the stages, explicit slacks, no code shared with ``quadmj.mpc``) and solved tightly by
OSQP (eps 1e-11, polished where polishing succeeds, else the ADMM solution at 1e-11)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

T_ROTOR = np.array([[0.5, -0.5], [0.5, 0.5]])


def reference_plan(design, settings, t, e0, *, rotor_max=None, strict=True):
    """The optimal du [N, 2] and slacks [N, nb] of the MPC QP at step t, error e0
    (strict=False: None where OSQP did not solve it, instead of failing)."""
    import osqp

    d, s = design, settings
    N, ne, nu = s.horizon, d.ne, 2
    lo_x, hi_x = np.array(s.x_min), np.array(s.x_max)
    bnd = [i for i in range(8) if np.isfinite(lo_x[i]) or np.isfinite(hi_x[i])]
    nb = len(bnd)
    if s.weights == "tracking":
        Q, R, QN = d.Q, d.R, d.P[t + N]
    else:
        Q = np.eye(ne)
        if d.integral:
            Q[8:, 8:] = np.diag(d.weights.Qi)
        R, QN = 0.5 * np.eye(2), 10.0 * np.eye(ne)
    # variables: e_1..e_N | du_0..du_{N-1} | s_1..s_N
    ie = lambda k: slice((k - 1) * ne, k * ne)  # noqa: E731
    iu = lambda k: slice(N * ne + k * nu, N * ne + (k + 1) * nu)  # noqa: E731
    isl = lambda k: slice(N * (ne + nu) + (k - 1) * nb, N * (ne + nu) + k * nb)  # noqa: E731
    n = N * (ne + nu + nb)
    H = np.zeros((n, n))
    g = np.zeros(n)
    for k in range(1, N + 1):
        H[ie(k), ie(k)] = QN if k == N else Q
        H[isl(k), isl(k)] = s.rho2 * np.eye(nb)
        g[isl(k)] = s.rho
    for k in range(N):
        H[iu(k), iu(k)] = R
    rows, lo, hi = [], [], []

    def add(row, a, b):
        rows.append(row), lo.append(a), hi.append(b)

    for k in range(N):  # e_{k+1} = A e_k + B du_k (e_0 given)
        A, B = d.A[t + k], d.B[t + k]
        for i in range(ne):
            row = np.zeros(n)
            row[ie(k + 1).start + i] = 1.0
            row[iu(k)] = -B[i]
            rhs = 0.0
            if k == 0:
                rhs = A[i] @ e0
            else:
                row[ie(k)] -= A[i]
            add(row, rhs, rhs)
    for k in range(N):  # hard input bounds
        u_ref = d.u_ref[t + k]
        for i in range(nu):
            row = np.zeros(n)
            if s.bounds == "rotor":
                row[iu(k)] = T_ROTOR[i]
                add(row, -T_ROTOR[i] @ u_ref, rotor_max - T_ROTOR[i] @ u_ref)
            else:
                row[iu(k).start + i] = 1.0
                add(row, s.u_min[i] - u_ref[i], s.u_max[i] - u_ref[i])
    for k in range(1, N + 1):  # soft state bounds: lo <= x* + dx + s, x* + dx - s <= hi
        x_ref = d.x_ref[t + k]
        for b, i in enumerate(bnd):
            row = np.zeros(n)
            row[ie(k).start + i] = 1.0
            row[isl(k).start + b] = 1.0
            add(row, lo_x[i] - x_ref[i], np.inf)
            row = np.zeros(n)
            row[ie(k).start + i] = 1.0
            row[isl(k).start + b] = -1.0
            add(row, -np.inf, hi_x[i] - x_ref[i])
            row = np.zeros(n)
            row[isl(k).start + b] = 1.0
            add(row, 0.0, np.inf)
    A_qp, lo_qp, hi_qp = sp.csc_matrix(np.array(rows)), np.array(lo), np.array(hi)
    for options in ({}, {"delta": 1e-9, "polish_refine_iter": 100, "scaling": 0}):
        solver = osqp.OSQP()
        solver.setup(
            sp.csc_matrix(np.triu(H)),
            g,
            A_qp,
            lo_qp,
            hi_qp,
            eps_abs=1e-11,
            eps_rel=1e-11,
            max_iter=1_000_000,
            polishing=True,
            verbose=False,
            **{"polish_refine_iter": 20, **options},
        )
        res = solver.solve(raise_error=False)
        if res.info.status == "solved" and res.info.status_polish == 1:
            break
    # polishing (an exact solve on the active set) fails on some ill-conditioned QPs; the
    # ADMM solution itself then meets residuals of 1e-11, still a tight reference
    if not strict and res.info.status != "solved":
        return None
    assert res.info.status == "solved", res.info.status
    du = res.x[N * ne : N * (ne + nu)].reshape(N, nu)
    slack = res.x[N * (ne + nu) :].reshape(N, nb)
    return du, slack
