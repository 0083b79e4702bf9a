"""Optimal trajectory generation: the regularized Newton method of the report (chapter 3).

Problem (report 3.1), with the sample convention of ``quadmj.cost``:

  min_{X, U} J(X, U)   s.t.  x[t+1] = F(x[t], u[t]), t = 0..TT-2,   x[0] = x0.

Iteration k, at a feasible trajectory (X, U):

1. Linearize: A_t = dF/dx, B_t = dF/du; gradients q_t, r_t, qT of J (``TrackingCost``).
2. Co-states lam_{TT-1} = qT, lam_t = q_t + A_t' lam_{t+1}; the reduced gradient of J
   with respect to u_t is r_t + B_t' lam_{t+1} (report 3.3).
3. Descent direction (report 3.3-3.8): the affine LQ problem with the cost's Hessians
   Q, R, QT (regularized Newton: the dynamics' second derivatives are dropped, 3.2-3.4), or,
   with ``method="exact"``, Q_t = Q + tau sum_i lam_{t+1,i} d^2F_i/dx^2 (likewise R_t,
   S_t; report 3.2-3.4) with tau = 1, halved while the LQ problem is not convex (some
   H_t not positive definite; tau = 0 is the regularized method), so that it stays
   solvable and its solution is a descent direction. The Riccati pass
   (``quadmj.lqr``) gives K_t, sigma_t and the direction (dX, dU).
4. Directional derivative dJ = sum q' dx + r' du + qT' dx_T (< 0 for a descent direction).
5. Armijo backtracking on the closed-loop update (report 3.4-3.5):
     u+_t = u_t + gamma sigma_t + K_t (x+_t - x_t),   x+_{t+1} = F(x+_t, u+_t),
   accept the first gamma = gamma0 beta^i with J(gamma) <= J + c gamma dJ and J finite.

Stopping (scale-free): -dJ <= rtol * J, i.e. the decrease the quadratic model predicts for
a full step (-dJ / 2) is a negligible fraction of the cost. The report's own test
(sum |du|^2 <= 1e-8) depends on the scale of the inputs; it is not used.

Armijo constant: ``armijo_c = 1e-4`` (conventional) by default. The report's c = 0.5 is
available (``NewtonOptions.report()``): a full Newton step sits exactly on that line for a
quadratic model, so it is often rejected and convergence becomes linear (x0.09/iteration).
"""

from __future__ import annotations

import dataclasses
import enum
import threading
import time
from collections.abc import Callable

import numpy as np

from quadmj import lqr
from quadmj.checks import is_int, is_real
from quadmj.cost import TrackingCost
from quadmj.discrete import DiscreteModel
from quadmj.errors import InputError

__all__ = [
    "ArmijoStep",
    "Direction",
    "IterationLog",
    "NewtonOptions",
    "NewtonResult",
    "Status",
    "armijo_search",
    "descent_direction",
    "quasi_static_guess",
    "solve",
]


class Status(enum.Enum):
    """Why the Newton iteration stopped."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    LINE_SEARCH_FAILED = "line_search_failed"
    DIVERGED = "diverged"

    @property
    def ok(self) -> bool:
        return self is Status.CONVERGED


METHODS = ("regularized", "exact")


@dataclasses.dataclass(frozen=True)
class NewtonOptions:
    """Settings of ``solve`` (keyword-only, validated).

    max_iterations: Newton steps at most. rtol: stop when -dJ <= rtol * J.
    armijo_c, armijo_beta, gamma0, max_trials: Armijo rule J(g) <= J + c g dJ with
      g = gamma0 beta^i, i < max_trials.
    method: "regularized" (the report) or "exact" (with the dynamics' curvature).
    store_iterates: iterations whose trajectories are kept (0 = initial guess), or "all".
    armijo_samples: step sizes at which J(g) is sampled for the first and last Armijo
      plots (0 = none).
    """

    max_iterations: int = 100
    rtol: float = 1e-10
    armijo_c: float = 1e-4
    armijo_beta: float = 0.7
    gamma0: float = 1.0
    max_trials: int = 20
    method: str = "regularized"
    store_iterates: tuple[int, ...] | str = ()
    armijo_samples: int = 0

    def __post_init__(self) -> None:
        def check(name, ok, want):
            if not ok:
                raise InputError(
                    f"NewtonOptions.{name} must be {want}, got {getattr(self, name)!r}"
                )

        check(
            "max_iterations",
            is_int(self.max_iterations) and self.max_iterations >= 0,
            "an int >= 0",
        )
        check("rtol", is_real(self.rtol) and self.rtol >= 0, "a number >= 0")
        check("armijo_c", is_real(self.armijo_c) and 0 < self.armijo_c < 1, "in (0, 1)")
        check("armijo_beta", is_real(self.armijo_beta) and 0 < self.armijo_beta < 1, "in (0, 1)")
        check("gamma0", is_real(self.gamma0) and self.gamma0 > 0, "positive")
        check("max_trials", is_int(self.max_trials) and self.max_trials >= 1, "an int >= 1")
        check("method", self.method in METHODS, f"one of {METHODS}")
        check(
            "armijo_samples",
            is_int(self.armijo_samples) and self.armijo_samples >= 0,
            "an int >= 0",
        )
        if self.store_iterates != "all":
            try:
                its = tuple(int(i) for i in self.store_iterates)
            except (TypeError, ValueError):
                its = None
            check(
                "store_iterates",
                its is not None and all(i >= 0 for i in its),
                "'all' or a tuple of iteration numbers >= 0",
            )
            object.__setattr__(self, "store_iterates", its)

    @classmethod
    def report(cls, **changes) -> NewtonOptions:
        """The report's line search: gamma0 = 1, c = 0.5, beta = 0.7, 20 trials."""
        return cls(
            **{"armijo_c": 0.5, "armijo_beta": 0.7, "gamma0": 1.0, "max_trials": 20, **changes}
        )

    def replace(self, **changes) -> NewtonOptions:
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class IterationLog:
    """One Newton iteration k (the step from iterate k to k+1).

    cost: J at iterate k. grad_norm: ||dJ/dU|| (reduced gradient). dJ: directional
    derivative along the direction (< 0). du_norm: ||dU|| (the report's descent measure).
    step: accepted gamma (0 if none). trials: (gamma, J(gamma)) of every Armijo trial.
    curvature: weight tau of the dynamics' curvature in the Hessian (1 = exact Newton,
      0 = the regularized method). time_s: wall time of the iteration.
    """

    k: int
    cost: float
    grad_norm: float
    dJ: float
    du_norm: float
    step: float
    trials: tuple[tuple[float, float], ...]
    curvature: float
    time_s: float


@dataclasses.dataclass(frozen=True)
class ArmijoProfile:
    """J along the closed-loop update at iteration k: J(gammas) with the Armijo line
    J + c gamma dJ and the tangent J + gamma dJ (for the report's Armijo plots)."""

    k: int
    cost: float
    dJ: float
    c: float
    gammas: np.ndarray
    costs: np.ndarray
    accepted: float


@dataclasses.dataclass(frozen=True)
class NewtonResult:
    """Outcome of ``solve``. x: [TT, n], u: [TT-1, m], the newest iterate (also on failure).

    K: [TT-1, m, n] the feedback gains of the last direction computed (from the final
    iterate when converged). iterates: {k: (X, U)} for the stored iterations.
    """

    x: np.ndarray
    u: np.ndarray
    cost: float
    status: Status
    message: str
    iterations: int
    log: tuple[IterationLog, ...]
    iterates: dict[int, tuple[np.ndarray, np.ndarray]]
    armijo_profiles: tuple[ArmijoProfile, ...]
    K: np.ndarray | None
    solve_time_s: float
    options: NewtonOptions

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def cost_history(self) -> np.ndarray:
        """J at iterates 0..iterations (the last entry is the returned cost)."""
        return np.array([it.cost for it in self.log if it.step > 0] + [self.cost])


def solve(
    model: DiscreteModel,
    cost: TrackingCost,
    x0,
    U0,
    options: NewtonOptions | None = None,
    *,
    callback: Callable[[IterationLog], None] | None = None,
) -> NewtonResult:
    """Run the Newton method from the input sequence U0: [TT-1, m] and initial state x0: [n].

    ``model``: a ``quadmj.discrete.DiscreteModel``; ``cost``: the tracking cost. The initial
    trajectory is the open-loop rollout of U0 from x0. ``callback`` receives each
    ``IterationLog`` (for progress bars).
    """
    opts = options or NewtonOptions()
    t_start = time.perf_counter()
    n, m, TT = model.nx, model.nu, cost.TT
    x0 = np.ascontiguousarray(x0, dtype=np.float64)
    U = np.ascontiguousarray(U0, dtype=np.float64)
    if x0.shape != (n,) or U.shape != (TT - 1, m):
        raise InputError(f"x0 must be [{n}] and U0 [{TT - 1}, {m}], got {x0.shape}, {U.shape}")
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(U))):
        raise InputError("x0 and U0 must be finite")
    if cost.x_ref.shape[1] != n or cost.u_ref.shape[1] != m:
        raise InputError(
            f"the cost is for n={cost.x_ref.shape[1]}, m={cost.u_ref.shape[1]} "
            f"but the model has n={n}, m={m}"
        )

    X = model.rollout(x0, U)
    J = cost.value(X, U)
    store_all = opts.store_iterates == "all"
    iterates = {0: (X, U)} if store_all or 0 in opts.store_iterates else {}
    log: list[IterationLog] = []
    # (k, X, U, K, sigma, J, dJ, gamma) of the first and newest steps, for Armijo plots
    steps: list[tuple] = []
    ws = _workspace(TT - 1, n, m, cost, model)

    def finish(status: Status, message: str, iterations: int, gains) -> NewtonResult:
        elapsed = time.perf_counter() - t_start  # the Armijo plots' samples are not timed
        return NewtonResult(
            x=X,
            u=U,
            cost=J,
            status=status,
            message=message,
            iterations=iterations,
            log=tuple(log),
            iterates=iterates,
            armijo_profiles=tuple(_armijo_profile(model, cost, s, opts) for s in steps),
            K=gains,
            solve_time_s=elapsed,
            options=opts,
        )

    if not np.isfinite(J) or not np.all(np.isfinite(X)):
        return finish(Status.DIVERGED, "the initial rollout is not finite", 0, None)
    for k in range(opts.max_iterations + 1):
        t_it = time.perf_counter()
        d = descent_direction(model, cost, X, U, method=opts.method, workspace=ws)
        if d.failure:
            return finish(Status.DIVERGED, f"{d.failure} at iteration {k}", k, None)
        stop = None
        if -d.dJ <= opts.rtol * J:
            stop = (
                Status.CONVERGED,
                f"converged: -dJ = {-d.dJ:.3g} <= rtol * J after {k} iterations",
            )
        elif k == opts.max_iterations:
            stop = (
                Status.MAX_ITERATIONS,
                f"not converged in {k} iterations "
                f"(-dJ / J = {-d.dJ / J:.3g} > rtol = {opts.rtol:g})",
            )
        search = None if stop else armijo_search(model, cost, X, U, J, d, opts)
        log.append(
            IterationLog(
                k,
                J,
                d.grad_norm,
                d.dJ,
                d.du_norm,
                search.gamma if search else 0.0,
                search.trials if search else (),
                d.tau,
                time.perf_counter() - t_it,
            )
        )
        if callback:
            callback(log[-1])
        if stop is not None:
            return finish(*stop, k, d.K.copy())
        if not search.gamma:
            return finish(
                Status.LINE_SEARCH_FAILED,
                f"no sufficient decrease in "
                f"{opts.max_trials} Armijo trials at iteration {k} (dJ = {d.dJ:.3g})",
                k,
                d.K.copy(),
            )
        if opts.armijo_samples:
            # keep the first and the newest step
            steps[min(len(steps), 1) :] = [
                (k, X, U, d.K.copy(), d.sigma.copy(), J, d.dJ, search.gamma)
            ]
        X, U, J = search.X, search.U, search.cost
        if store_all or (k + 1) in opts.store_iterates:
            iterates[k + 1] = (X, U)
    raise AssertionError("unreachable")  # pragma: no cover


class _Workspace:
    """Buffers reused across iterations (T stages, n states, m inputs) and, through
    ``_workspace``, across the solves of one thread (fresh buffers of ~1 MB cost ~500
    page faults per solve, as much time as an iteration)."""

    def __init__(self, T: int, n: int, m: int, cost: TrackingCost, model=None) -> None:
        scratch = getattr(model, "direction_scratch", None)
        self.key = (T, n, m, type(model))
        self.scratch = scratch(T) if scratch is not None else None
        self.K = np.empty((T, m, n))
        self.sigma = np.empty((T, m))
        self.P = np.empty((T + 1, n, n))
        self.p = np.empty((T + 1, n))
        self.lam = np.empty((T + 1, n))
        self.dX = np.empty((T + 1, n))
        self.dU = np.empty((T, m))
        self.zero_dx = np.zeros(n)
        self.Q1, self.R1, self.S1 = cost.Q[None], cost.R[None], np.zeros((1, m, n))


_CACHE = threading.local()


def _workspace(T: int, n: int, m: int, cost: TrackingCost, model) -> _Workspace:
    """This thread's workspace for the shape (the last one kept), with ``cost``'s weights."""
    ws = getattr(_CACHE, "ws", None)
    if ws is None or ws.key != (T, n, m, type(model)):
        ws = _CACHE.ws = _Workspace(T, n, m, cost, model)
    ws.Q1, ws.R1 = cost.Q[None], cost.R[None]
    return ws


@dataclasses.dataclass(frozen=True)
class Direction:
    """A Newton direction at (X, U): the affine law du = K dx + sigma (K: [T, m, n],
    sigma: [T, m]) and its rollout on the linearization (dX: [T+1, n], dU: [T, m]); dJ the
    directional derivative, du_norm = ||dU||, grad_norm = ||dJ/dU||, tau the curvature
    weight used. ``failure`` names why no direction exists ('' when one does); the arrays
    are the solver's buffers, overwritten by the next call."""

    K: np.ndarray
    sigma: np.ndarray
    dX: np.ndarray
    dU: np.ndarray
    dJ: float
    du_norm: float
    grad_norm: float
    tau: float
    failure: str = ""


def descent_direction(
    model: DiscreteModel, cost: TrackingCost, X, U, *, method: str, workspace: _Workspace
) -> Direction:
    """Steps 1-4 of the module docstring: linearize, co-states, the Riccati pass, dJ.
    (A model with ``direction_into``, e.g. ``EulerQuadrotor``, does the regularized
    method's steps in one compiled pass.)"""
    ws = workspace
    if method == "regularized" and ws.scratch is not None:
        failed, dJ, grad_norm, du_norm, finite = model.direction_into(
            X, U, cost, ws.K, ws.sigma, ws.dX, ws.dU, ws.scratch
        )
        return _direction(ws, failed, dJ, grad_norm, 0.0, du_norm=du_norm, gains_finite=finite)
    A, B = (np.ascontiguousarray(a, dtype=np.float64) for a in model.linearize(X, U))
    st = model.structure or lqr.Structure.of(A, B)
    q, r, qT = cost.gradients(X, U)
    lqr.costates_into(A, st.dk, st.dj, q, qT, ws.lam)
    with np.errstate(over="ignore", invalid="ignore"):
        # The open-loop gradient grows like the unstable Euler-discretized pendulum
        # modes over the horizon (it overflows beyond ~10^5 steps); only logged.
        grad_norm = float(np.linalg.norm(r + np.einsum("tij,ti->tj", B, ws.lam[1:])))

    own = getattr(model, "riccati_into", None)  # a model's own compiled pass, if any
    kernel = lqr.riccati_kernel(model.nx, model.nu)

    def riccati(Q, R, S) -> int:
        if own is not None:
            return own(A, B, Q, R, S, q, r, cost.QT, qT, ws.K, ws.sigma, ws.P, ws.p)
        return kernel(A, B, *st, Q, R, S, q, r, cost.QT, qT, ws.K, ws.sigma, ws.P, ws.p)

    tau = 0.0
    if method == "exact":
        # Newton's Hessian is the cost's plus tau times the dynamics' curvature; tau = 1
        # is exact Newton. Where the LQ problem is not convex (some H_t not positive
        # definite), tau is halved until it is (tau = 0 is the regularized method).
        Hxx, Huu, Hux = model.second_order(X, U, ws.lam)
        tau = 1.0
        while tau > 0.0 and riccati(ws.Q1 + tau * Hxx, ws.R1 + tau * Huu, tau * Hux) >= 0:
            tau = 0.0 if tau < 1.0 / 64 else 0.5 * tau
    failed = -1 if tau > 0.0 else riccati(ws.Q1, ws.R1, ws.S1)
    dJ = np.nan
    if failed < 0:
        lqr.forward_into(A, B, *st, ws.K, ws.sigma, ws.zero_dx, ws.dX, ws.dU)
        dJ = float(np.sum(q * ws.dX[:-1]) + np.sum(r * ws.dU) + qT @ ws.dX[-1])
    return _direction(ws, failed, dJ, grad_norm, tau)


def _direction(
    ws: _Workspace, failed: int, dJ: float, grad_norm: float, tau: float, *,
    du_norm: float | None = None, gains_finite: bool | None = None,
) -> Direction:  # fmt: skip
    """The ``Direction`` in the workspace's buffers, with the one failure exit: a Riccati
    pass that stopped at stage ``failed`` (>= 0), or a non-finite result. ``du_norm`` and
    ``gains_finite`` (computed here unless given): ||dU|| and whether K is finite."""
    if failed >= 0:
        return Direction(
            ws.K, ws.sigma, ws.dX, ws.dU, np.nan, np.nan, grad_norm, tau,
            f"Riccati pass failed at stage {failed} (H not positive definite)",
        )  # fmt: skip
    if gains_finite is None:
        gains_finite = bool(np.all(np.isfinite(ws.K)))
    if du_norm is None:
        du_norm = float(np.linalg.norm(ws.dU))
    failure = "" if np.isfinite(dJ) and gains_finite else "non-finite direction"
    return Direction(ws.K, ws.sigma, ws.dX, ws.dU, dJ, du_norm, grad_norm, tau, failure)


@dataclasses.dataclass(frozen=True)
class ArmijoStep:
    """The outcome of ``armijo_search``: the accepted gamma (0.0 if none) with its
    trajectory and cost, and (gamma, J(gamma)) of every trial."""

    gamma: float
    X: np.ndarray | None
    U: np.ndarray | None
    cost: float
    trials: tuple[tuple[float, float], ...]


def armijo_search(
    model: DiscreteModel, cost: TrackingCost, X, U, J: float, d: Direction, opts: NewtonOptions
) -> ArmijoStep:
    """Step 5: backtrack gamma = gamma0 beta^i on the closed-loop update until
    J(gamma) <= J + c gamma dJ with J(gamma) finite (a non-finite cost is no decrease)."""
    gamma, trials = opts.gamma0, []
    for _ in range(opts.max_trials):
        Xn, Un, Jn = _update(model, cost, X, U, d.K, d.sigma, gamma)
        trials.append((gamma, Jn))
        if np.isfinite(Jn) and Jn <= J + opts.armijo_c * gamma * d.dJ:
            return ArmijoStep(gamma, Xn, Un, Jn, tuple(trials))
        gamma *= opts.armijo_beta
    return ArmijoStep(0.0, None, None, np.inf, tuple(trials))


def _update(model, cost, X, U, K, sigma, gamma: float):
    """The closed-loop update at step size gamma and its cost: (X+, U+, J(X+, U+)), in one
    compiled pass when the model has ``closed_loop_cost``."""
    fused = getattr(model, "closed_loop_cost", None)
    if fused is not None:
        return fused(X, U, K, sigma, gamma, cost)
    Xn, Un = model.closed_loop(X, U, K, sigma, gamma)
    return Xn, Un, cost.value(Xn, Un)


def _armijo_profile(model, cost, step, opts: NewtonOptions) -> ArmijoProfile:
    k, X, U, K, sigma, J, dJ, accepted = step
    gammas = np.linspace(0.0, opts.gamma0, opts.armijo_samples)
    costs = np.array([_update(model, cost, X, U, K, sigma, g)[2] for g in gammas])
    return ArmijoProfile(k, J, dJ, opts.armijo_c, gammas, costs, accepted)


def quasi_static_guess(model, x_ref, u_ref, x0, *, Q, R):
    """The assignment's initial guess: the quasi-static path (hover at every reference
    position, inputs u_ref) tracked in closed loop by the LQR designed at the first
    equilibrium. Returns (X [TT, n], U [TT-1, m]), a feasible trajectory from x0."""
    x_ref = np.asarray(x_ref, dtype=float)
    u_ref = np.asarray(u_ref, dtype=float)
    Xqs = np.zeros_like(x_ref)
    Xqs[:, :2] = x_ref[:, :2]  # hover at the reference position: angles and rates zero
    A, B = model.linearize(Xqs[:1], u_ref[:1])
    gains = lqr.riccati(np.repeat(A, 400, 0), np.repeat(B, 400, 0), Q, R, Q)
    K = np.ascontiguousarray(np.repeat(gains.K[:1], len(u_ref), 0))
    sigma = np.zeros_like(u_ref)
    Xqs[0] = x0
    X, U = model.closed_loop(Xqs, u_ref, K, sigma, 0.0)
    return X, U
