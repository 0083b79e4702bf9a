"""Linear time-varying MPC about the optimal trajectory (report 4.2), solved by OSQP.

At step t, with the tracking design's error e = [x - x*; z] (``quadmj.tracking``) and the
linearization (A_t, B_t) along the padded optimal trajectory, the QP over the horizon N is

  min  sum_{k=0}^{N-1} 1/2 e_k' Q e_k + 1/2 du_k' R du_k  +  1/2 e_N' P_{t+N} e_N
       + rho sum_k 1' s_k + 1/2 rho2 |s_k|^2
  s.t. e_0 = e_measured                                  (the measured state: no bound)
       e_{k+1} = A_{t+k} e_k + B_{t+k} du_k,  k = 0..N-1  (the terminal state is tied too)
       0 <= T (u*_{t+k} + du_k) <= rotor_max             (hard, bounds="rotor")
       or u_min <= u*_{t+k} + du_k <= u_max               (hard, bounds="report")
       x_min - s_k <= x*_{t+k} + dx_k <= x_max + s_k,  s_k >= 0,  k = 1..N  (soft)

and u_t = u*_t + du_0. T = [[1/2, -1/2], [1/2, 1/2]] maps u = [Fs, Fd] to the rotor
thrusts f = [Fl, Fr] = [(Fs - Fd)/2, (Fs + Fd)/2]; each lies in [0, rotor_max] (default
the design's ``Params.rotor_max``, (M + m) g).

The state bounds are soft (exact L1 penalty rho plus a small quadratic rho2), so a
perturbed start never makes the QP infeasible (the report's MPC imposed them on the
measured state and crashed); they apply to predicted states only.

Weights: ``weights="tracking"`` (default) uses the tracking LQR's Q, R and its cost-to-go
P_{t+N} as terminal weight, so with no active constraint the MPC input is the LQR input.
``weights="report"`` is the report's Q = I, R = 0.5 I, terminal QT = 10 I.

End of the trajectory: the design is padded by N samples (the reference holds its final
equilibrium), so the horizon keeps its length up to the last step.

The QP is built once (scipy CSC with the sparsity pattern of every A_t, B_t), and each
step only updates numbers: ``update(Px=, Ax=, l=, u=)`` for the terminal weight, the
dynamics blocks, the measured state and the shifted bounds, then a warm start from the
previous solution (as it is by default, or shifted by one stage). A QP that OSQP does
not solve is recorded (step, status) and the step falls back to the shifted previous
plan (or, at the first step, the LQR law saturated to the input bounds): NaN never
reaches the plant. The applied input always satisfies the hard bounds: a solution
marginally outside them (OSQP's tolerance) is projected back (in rotor space for
bounds="rotor"; the largest excess is recorded as ``clipped``).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp

from quadmj.errors import InputError
from quadmj.model import NU, NX
from quadmj.tracking import TrackingDesign

__all__ = ["ROTOR_MATRIX", "MPCController", "MPCSettings", "OSQPSettings", "rotor_limit"]

INF = np.inf
_DYN = 6  # first source id of the dynamics entries in the OSQP constraint matrix
BOUNDS = ("rotor", "report")
ROTOR_MATRIX = np.array([[0.5, -0.5], [0.5, 0.5]])  # f = [Fl, Fr] = T [Fs, Fd]
_ROTOR_INV = np.linalg.inv(ROTOR_MATRIX)


def rotor_limit(params) -> float:
    """The per-rotor thrust limit of ``params`` [N]: ``Params.rotor_max`` where it exists,
    else (M + m) g (thrust-to-weight ratio 2)."""
    value = getattr(params, "rotor_max", None)
    return float(value) if value is not None else float((params.M + params.m) * params.g)


@dataclasses.dataclass(frozen=True)
class OSQPSettings:
    """OSQP options used for every solve (see OSQP's documentation).

    The duality-gap check of OSQP 1.x costs many iterations for little; it is off, and
    the residual tolerances are 1e-5 (see the benchmark for the inputs' distance to a
    tightly solved QP). Termination is checked every 5 iterations and rho adapted every
    25 (OSQP's default interval, 0, is chosen from measured setup time and makes the
    iteration counts vary from run to run)."""

    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 4000
    check_dualgap: bool = False
    polishing: bool = False
    adaptive_rho: bool = True
    warm_starting: bool = True
    scaling: int = 10
    rho: float = 0.1
    check_termination: int = 5
    adaptive_rho_interval: int = 25
    polish_refine_iter: int = 3

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class MPCSettings:
    """horizon: N stages (0.2 s at dt = 0.01). bounds: "rotor" (default: each rotor
    thrust in [0, rotor_max], rotor_max None -> the design's limit, ``rotor_limit``) or
    "report" (u_min <= [Fs, Fd] <= u_max, the report's |Fs| <= 10, |Fd| <= 0.5).
    u_min, u_max [2]: the "report" input bounds [N].
    x_min, x_max [8]: soft state bounds (+-inf where unbounded). weights: "tracking" or
    "report". rho, rho2: exact-penalty weights of the slacks. soft_row_scale: the soft
    bound rows are multiplied by this factor (a per-row conditioning that OSQP's scaling
    does not find; it cuts the iterations where those bounds are active by ~2-4x).
    shift_warm_start: warm start from the previous solution shifted by one stage; the
    default is OSQP's own warm start from the previous solution as it is, which needs
    fewer iterations here where the soft bounds become active (see the benchmark)."""

    horizon: int = 20
    bounds: str = "rotor"
    rotor_max: float | None = None
    u_min: tuple[float, ...] = (-10.0, -0.5)
    u_max: tuple[float, ...] = (10.0, 0.5)
    x_min: tuple[float, ...] = (-0.1, -0.1, -0.5, -0.5, -INF, -INF, -INF, -INF)
    x_max: tuple[float, ...] = (2.1, 1.1, 0.5, 0.5, INF, INF, INF, INF)
    weights: str = "tracking"
    rho: float = 1e4
    rho2: float = 10.0
    soft_row_scale: float = 100.0
    shift_warm_start: bool = False
    osqp: OSQPSettings = dataclasses.field(default_factory=OSQPSettings)

    def __post_init__(self) -> None:
        if (
            isinstance(self.horizon, bool)
            or not isinstance(self.horizon, (int, np.integer))
            or self.horizon < 1
        ):
            raise InputError(f"MPC horizon must be an integer >= 1, got {self.horizon!r}")
        for name, size in (("u_min", NU), ("u_max", NU), ("x_min", NX), ("x_max", NX)):
            value = tuple(float(v) for v in np.ravel(getattr(self, name)))
            if len(value) != size or any(np.isnan(value)):
                raise InputError(f"{name} must be {size} numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        if not np.all(np.isfinite(self.u_min + self.u_max)):
            raise InputError("input bounds must be finite")
        if np.any(np.array(self.u_min) >= np.array(self.u_max)) or np.any(
            np.array(self.x_min) >= np.array(self.x_max)
        ):
            raise InputError("every lower bound must be below its upper bound")
        if self.bounds not in BOUNDS:
            raise InputError(f"bounds must be one of {BOUNDS}, got {self.bounds!r}")
        if self.rotor_max is not None:
            if (
                isinstance(self.rotor_max, bool)
                or not (
                    isinstance(self.rotor_max, (int, float, np.floating)) and self.rotor_max > 0
                )
                or not np.isfinite(self.rotor_max)
            ):
                raise InputError(
                    f"rotor_max must be a positive number of newtons, got {self.rotor_max!r}"
                )
            object.__setattr__(self, "rotor_max", float(self.rotor_max))
        if self.weights not in ("tracking", "report"):
            raise InputError(f"weights must be 'tracking' or 'report', got {self.weights!r}")
        if not (self.rho > 0 and self.rho2 >= 0):
            raise InputError("rho must be > 0 and rho2 >= 0")

    @property
    def bounded(self) -> np.ndarray:
        """Indices of the states with a finite bound."""
        lo, hi = np.array(self.x_min), np.array(self.x_max)
        return np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))


class MPCController:
    """MPC tracking controller; ``u = mpc(t, x_measured)`` after ``reset()``.

    ``stats`` after a run: solve_time_ms [steps] (OSQP's own solve time), call_time_ms
    [steps] (the whole controller call), iterations [steps], status [steps] (OSQP status
    strings), failures [(step, status)], fallbacks (count), clipped (largest input bound
    violation of an OSQP solution that was projected back, N), slack_max [steps].
    """

    def __init__(self, design: TrackingDesign, settings: MPCSettings | None = None) -> None:
        import osqp

        self.design = design
        self.settings = s = settings or MPCSettings()
        N = s.horizon
        if design.steps < N:
            raise InputError(f"the design has {design.steps} steps, fewer than the horizon {N}")
        self.name = "mpc"
        self.N = N
        ne, nu = design.ne, NU
        self.ne, self.nu = ne, nu
        self.bounded = s.bounded
        nb = len(self.bounded)
        self.nb = nb
        # variable layout: e_0..e_N | du_0..du_{N-1} | s_1..s_N
        self.iu0 = (N + 1) * ne
        self.is0 = self.iu0 + N * nu
        self.nvar = self.is0 + N * nb
        self._build_weights()
        self._build_constraints()
        self._solver = osqp.OSQP()
        self._solver.setup(
            self.P0, self.q, self.Aqp, self.l0, self.u0, verbose=False, **s.osqp.as_dict()
        )
        self._shift_x, self._shift_y = self._shift_maps()
        self.reset()

    # -- construction -----------------------------------------------------------------
    def _weights(self):
        d, s = self.design, self.settings
        if s.weights == "report":
            Q = np.eye(self.ne)
            if d.integral:
                Q[NX:, NX:] = np.diag(d.weights.Qi)
            R = 0.5 * np.eye(NU)
            terminal = np.repeat((10.0 * np.eye(self.ne))[None], len(d.P), 0)
            return Q, R, terminal
        return d.Q, d.R, d.P

    def _build_weights(self) -> None:
        N, ne, nb = self.N, self.ne, self.nb
        Q, R, terminal = self._weights()
        self._terminal = terminal  # [steps+1, ne, ne]
        blocks = [sp.csc_matrix(Q)] * N + [sp.csc_matrix(np.ones((ne, ne)))]
        blocks += [sp.csc_matrix(R)] * N
        blocks += [sp.identity(N * nb, format="csc") * self.settings.rho2]
        P = sp.block_diag(blocks, format="csc")
        P = sp.triu(P, format="csc")
        P.sort_indices()
        # positions of the terminal block's upper triangle in P.data, row/col per entry
        rows = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))  # column index
        cols_of = rows
        rows_of = P.indices
        start = N * ne
        term = (cols_of >= start) & (cols_of < start + ne)
        self._term_pos = np.flatnonzero(term)
        self._term_rc = (rows_of[term] - start, cols_of[term] - start)
        self.P0 = P
        self._Px = P.data.copy()
        self._Px[self._term_pos] = terminal[N][self._term_rc]
        self.P0.data[:] = self._Px
        self.q = np.zeros(self.nvar)
        self.q[self.is0 :] = self.settings.rho

    def _build_constraints(self) -> None:
        d, s = self.design, self.settings
        N, ne, nu, nb = self.N, self.ne, self.nu, self.nb
        # the sparsity pattern of every A_t, B_t along the design (union), fixed entries kept
        patA = np.any(d.A != 0, axis=0)
        patB = np.any(d.B != 0, axis=0)
        self._patA = np.argwhere(patA)
        self._patB = np.argwhere(patB)
        rows, cols, src = [], [], []
        # src ids: 0 = +1, 1 = -1, 2 = +kappa, 3 = -kappa (the soft-bound rows are scaled
        # by kappa, which speeds OSQP up where they are active), 4 = +1/2, 5 = -1/2 (the
        # rotor rows T du), 6.. = dynamics entries
        nA, nB = len(self._patA), len(self._patB)
        per_stage = nA + nB
        r = 0
        for i in range(ne):  # e_0 = measured
            rows.append(r + i), cols.append(i), src.append(0)
        r += ne
        for k in range(N):  # e_{k+1} - A e_k - B du_k = 0
            for i in range(ne):
                rows.append(r + i), cols.append((k + 1) * ne + i), src.append(0)
            for n_, (i, j) in enumerate(self._patA):
                rows.append(r + i), cols.append(k * ne + j), src.append(_DYN + k * per_stage + n_)
            for n_, (i, j) in enumerate(self._patB):
                rows.append(r + i), cols.append(self.iu0 + k * nu + j)
                src.append(_DYN + k * per_stage + nA + n_)
            r += ne
        self._r_dyn = (ne, r)
        rotor = s.bounds == "rotor"
        for k in range(N):  # input bounds: T du_k (rotor) or du_k (report)
            for i in range(nu):
                for j in range(nu):
                    if rotor:
                        value = 4 if ROTOR_MATRIX[i, j] > 0 else 5
                    elif i == j:
                        value = 0
                    else:
                        continue
                    rows.append(r + k * nu + i), cols.append(self.iu0 + k * nu + j)
                    src.append(value)
        self._r_u = r
        r += N * nu
        for k in range(1, N + 1):  # soft state bounds: dx + s >= lo', dx - s <= hi'
            for b, i in enumerate(self.bounded):
                s_col = self.is0 + (k - 1) * nb + b
                rows.append(r), cols.append(k * ne + i), src.append(2)
                rows.append(r), cols.append(s_col), src.append(2)
                rows.append(r + 1), cols.append(k * ne + i), src.append(2)
                rows.append(r + 1), cols.append(s_col), src.append(3)
                r += 2
        self._r_x = r - 2 * N * nb
        for n_ in range(N * nb):  # s >= 0
            rows.append(r + n_), cols.append(self.is0 + n_), src.append(0)
        self._r_s = r
        r += N * nb
        self.ncon = r
        src = np.array(src)
        # build with ids 1..nnz so that explicit zeros survive and each entry is traceable
        ids = np.arange(1, len(src) + 1, dtype=float)
        M = sp.csc_matrix((ids, (rows, cols)), shape=(self.ncon, self.nvar))
        M.sort_indices()
        order = M.data.astype(int) - 1  # for each CSC slot, the entry it holds
        self._slot_src = src[order]
        kappa = self.settings.soft_row_scale
        const = np.array([1.0, -1.0, kappa, -kappa, 0.5, -0.5, 0.0])
        const = const[np.minimum(self._slot_src, _DYN)]
        self._dyn_slots = np.flatnonzero(self._slot_src >= _DYN)
        self._dyn_src = self._slot_src[self._dyn_slots] - _DYN
        # dynamics values for every time step, [steps, per_stage], entries -A, -B
        A_vals = -d.A[:, self._patA[:, 0], self._patA[:, 1]]
        B_vals = -d.B[:, self._patB[:, 0], self._patB[:, 1]]
        self._dyn_vals = np.ascontiguousarray(np.hstack([A_vals, B_vals]))
        self._per_stage = per_stage
        self._Ax = const
        self.Aqp = M
        self._fill_Ax(0)
        self.Aqp.data[:] = self._Ax
        # bounds for every time step
        if rotor:  # 0 <= T (u* + du) <= rotor_max
            self.rotor_max = s.rotor_max if s.rotor_max is not None else rotor_limit(d.params)
            f_ref = d.u_ref @ ROTOR_MATRIX.T
            self._du_lo = -f_ref  # [steps, 2], rows of T du
            self._du_hi = self.rotor_max - f_ref
        else:
            self.rotor_max = None
            self._du_lo = np.array(s.u_min) - d.u_ref  # [steps, 2]
            self._du_hi = np.array(s.u_max) - d.u_ref
        lo, hi = np.array(s.x_min)[self.bounded], np.array(s.x_max)[self.bounded]
        self._dx_lo = lo - d.x_ref[:, self.bounded]  # [steps+1, nb]
        self._dx_hi = hi - d.x_ref[:, self.bounded]
        self.l0 = np.zeros(self.ncon)
        self.u0 = np.zeros(self.ncon)
        self.l0[self._r_s :] = 0.0
        self.u0[self._r_s :] = INF
        self._fill_bounds(0, np.zeros(ne))

    def _fill_Ax(self, t: int) -> None:
        vals = self._dyn_vals[t : t + self.N].ravel()
        self._Ax[self._dyn_slots] = vals[self._dyn_src]

    def _fill_bounds(self, t: int, e0: np.ndarray) -> None:
        N, ne, nu, nb = self.N, self.ne, self.nu, self.nb
        l, u = self.l0, self.u0
        l[:ne] = u[:ne] = e0
        ru = self._r_u
        l[ru : ru + N * nu] = self._du_lo[t : t + N].ravel()
        u[ru : ru + N * nu] = self._du_hi[t : t + N].ravel()
        rx = self._r_x
        lo = self._dx_lo[t + 1 : t + N + 1]  # [N, nb]
        hi = self._dx_hi[t + 1 : t + N + 1]
        rows_lo = rx + 2 * np.arange(N * nb)
        kappa = self.settings.soft_row_scale
        l[rows_lo] = kappa * lo.ravel()
        u[rows_lo] = INF
        l[rows_lo + 1] = -INF
        u[rows_lo + 1] = kappa * hi.ravel()

    def _shift_maps(self):
        """Index maps for warm-starting from the previous solution shifted by one stage."""
        N, ne, nu, nb = self.N, self.ne, self.nu, self.nb
        x_idx = np.arange(self.nvar)
        for k in range(N + 1):  # e_k <- e_{k+1} (e_N <- e_N)
            x_idx[k * ne : (k + 1) * ne] = np.arange(min(k + 1, N) * ne, (min(k + 1, N) + 1) * ne)
        for k in range(N):
            src = min(k + 1, N - 1)
            x_idx[self.iu0 + k * nu : self.iu0 + (k + 1) * nu] = self.iu0 + src * nu + np.arange(nu)
            x_idx[self.is0 + k * nb : self.is0 + (k + 1) * nb] = self.is0 + src * nb + np.arange(nb)
        y_idx = np.arange(self.ncon)
        r0, r1 = self._r_dyn
        for k in range(N):
            src = min(k + 1, N - 1)
            y_idx[r0 + k * ne : r0 + (k + 1) * ne] = r0 + src * ne + np.arange(ne)
            y_idx[self._r_u + k * nu : self._r_u + (k + 1) * nu] = (
                self._r_u + src * nu + np.arange(nu)
            )
            y_idx[self._r_x + 2 * k * nb : self._r_x + 2 * (k + 1) * nb] = (
                self._r_x + 2 * src * nb + np.arange(2 * nb)
            )
            y_idx[self._r_s + k * nb : self._r_s + (k + 1) * nb] = (
                self._r_s + src * nb + np.arange(nb)
            )
        return x_idx, y_idx

    # -- running ----------------------------------------------------------------------
    def reset(self) -> None:
        self.z = np.zeros(2)
        self._prev = None  # (x, y) of the last solution
        self._plan = None  # du plan [N, 2] of the last good solution and its step
        self.stats = {
            "solve_time_ms": [],
            "call_time_ms": [],
            "iterations": [],
            "status": [],
            "failures": [],
            "fallbacks": 0,
            "clipped": 0.0,
            "slack_max": [],
        }

    def solve_qp(self, t: int, e0: np.ndarray):
        """Update the QP for step t and measured error e0, solve it; returns OSQP's result."""
        self._Px[self._term_pos] = self._terminal[t + self.N][self._term_rc]
        self._fill_Ax(t)
        self._fill_bounds(t, e0)
        self._solver.update(Px=self._Px, Ax=self._Ax, l=self.l0, u=self.u0)
        if self._prev is not None and self.settings.shift_warm_start:
            x_prev, y_prev = self._prev
            self._solver.warm_start(x=x_prev[self._shift_x], y=y_prev[self._shift_y])
        return self._solver.solve(raise_error=False)

    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, float]:
        """The input u [2] projected onto the hard bounds (in rotor space for
        bounds="rotor": each rotor thrust clipped to [0, rotor_max]), and the largest
        excess before projection [N]."""
        if self.rotor_max is not None:
            f = ROTOR_MATRIX @ u
            excess = float(max(-f.min(), f.max() - self.rotor_max, 0.0))
            return _ROTOR_INV @ np.clip(f, 0.0, self.rotor_max), excess
        lo, hi = np.array(self.settings.u_min), np.array(self.settings.u_max)
        excess = float(np.max(np.maximum(lo - u, u - hi), initial=0.0))
        return np.clip(u, lo, hi), excess

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        d, st = self.design, self.stats
        k = min(t, d.steps - self.N)
        e0 = d.error(t, x, self.z)
        res = self.solve_qp(k, e0)
        status = res.info.status
        st["solve_time_ms"].append(1e3 * res.info.solve_time)
        st["iterations"].append(res.info.iter)
        st["status"].append(status)
        ok = res.info.status_val in (1, 2) and np.all(np.isfinite(res.x))  # solved (inaccurate)
        if ok:
            du = res.x[self.iu0 : self.iu0 + self.N * self.nu].reshape(self.N, self.nu)
            self._prev = (res.x.copy(), res.y.copy())
            self._plan = (t, du.copy())
            u = d.u_ref[k] + du[0]
            st["slack_max"].append(float(np.max(res.x[self.is0 :], initial=0.0)))
        else:
            st["failures"].append((t, status))
            st["fallbacks"] += 1
            self._prev = None
            if self._plan is not None and t - self._plan[0] < self.N:
                t_plan, du_plan = self._plan
                u = d.u_ref[k] + du_plan[t - t_plan]
            else:
                u = d.u_ref[k] + d.K[k] @ e0
            st["slack_max"].append(float("nan"))
        u, violation = self.saturate(u)
        st["clipped"] = max(st["clipped"], violation)
        if d.integral:
            self.z = d.integrate(t, x, self.z)
        st["call_time_ms"].append(1e3 * (time.perf_counter() - t0))
        return u
