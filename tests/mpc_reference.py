"""An independent reference for the MPC QP: built plainly from its definition (loops over
the stages, explicit slacks, no code shared with ``quadmj.mpc``) and solved tightly by
OSQP (eps 1e-11, polished; where OSQP's polish fails, the KKT system on the active set of
its duals, certified as a KKT point, else the ADMM solution at 1e-11)."""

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
    if not strict and res.info.status != "solved":
        return None
    assert res.info.status == "solved", res.info.status
    x = res.x
    if res.info.status_polish != 1:
        # polishing fails on a few ill-conditioned QPs (2 of 100 along a hard closed loop),
        # and the ADMM solution at residuals of 1e-11 can then be ~2e-6 off in du: solve
        # the KKT system on the active set that ADMM's duals name, and keep it if it is a
        # KKT point (feasible to 1e-9, multipliers of the right signs)
        x = _kkt_solution(H, g, A_qp.toarray(), lo_qp, hi_qp, res.y, x)
    du = x[N * ne : N * (ne + nu)].reshape(N, nu)
    slack = x[N * (ne + nu) :].reshape(N, nb)
    return du, slack


def _kkt_solution(H, g, A, lo, hi, y, x_admm):
    """min 1/2 x'Hx + g'x s.t. lo <= Ax <= hi, solved exactly on the active set of the
    duals y (y < 0: lower bound, y > 0: upper, equalities always); x_admm unless the
    result is a certified KKT point: feasible to 1e-9 and stationary to 1e-9 relative with
    multipliers of the right signs (found by bounded least squares, since the active
    rows can be dependent and their multipliers then not unique)."""
    from scipy.optimize import lsq_linear

    eq = lo == hi
    lower = ~eq & (y < -1e-10)
    upper = ~eq & (y > 1e-10)
    act = np.flatnonzero(eq | lower | upper)
    b = np.where(upper, hi, lo)[act]
    n, m = H.shape[0], act.size
    K = np.block([[H, A[act].T], [A[act], np.zeros((m, m))]])
    try:
        x = np.linalg.solve(K, np.r_[-g, b])[:n]
    except np.linalg.LinAlgError:
        return x_admm
    Ax = A @ x
    scale = 1.0 + np.abs(Ax)
    if not (np.all(Ax >= lo - 1e-9 * scale) and np.all(Ax <= hi + 1e-9 * scale)):
        return x_admm
    lb = np.where(upper[act], 0.0, -np.inf)
    ub = np.where(lower[act], 0.0, np.inf)
    grad = H @ x + g
    fit = lsq_linear(A[act].T, -grad, bounds=(lb, ub), lsmr_tol="auto", tol=1e-14)
    stationary = np.linalg.norm(A[act].T @ fit.x + grad) <= 1e-9 * (1.0 + np.linalg.norm(g))
    return x if stationary else x_admm
