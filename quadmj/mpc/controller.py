"""The MPC tracking controller: a QP back end per step, its time budget, the fallback.

``u = mpc(t, x_measured)`` after ``reset()``. At step t (k = min(t, last), the horizon
keeps its length at the end of the padded design), with e0 = [x - x*_t; z]:

1. ``backend.update(k, e0)`` and ``backend.solve()``, timed on the wall clock;
2. the plan is used if the QP was solved and within ``budget_ms`` (the solver also gets
   the budget as its own time limit); otherwise the step falls back to the last good
   plan shifted to this step (du_{t - t_plan}), or, with no plan left (the first step,
   or N steps without a good solve), to the LQR law u*_k + K_k e0;
3. the input is projected onto the hard bounds (in rotor space for bounds="rotor"; a
   fallback or a solver's tolerance may leave it marginally outside) and applied;
4. the integral state advances, z[t+1] = z[t] + dt (p - p*_t).

Statistics (``MPCStats``, a read-only mapping of its fields for ``ClosedLoop``):
deadline_misses counts the steps whose whole controller call took longer than the
control period dt; budget_overruns the QPs that took longer than the budget.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator, Mapping

import numpy as np

from quadmj.errors import InputError
from quadmj.tracking import TrackingDesign

from .backend import QPBackend, QPSolution
from .problem import MPCProblem
from .settings import MPCSettings

__all__ = ["MPCController", "MPCStats", "make_backend"]


@dataclasses.dataclass
class MPCStats(Mapping):
    """Per step [steps]: solve_time_ms (the solver's own), qp_time_ms (update + solve,
    wall clock; what the budget is checked against), qp_cpu_ms (the same on this
    thread's CPU clock: without the time other processes took the core), call_time_ms
    (the whole controller call), iterations, status (the solver's words), slack_max
    (NaN where not solved). Counts: failures [(step,
    status)], fallbacks (steps that did not apply a fresh plan), budget_overruns (QPs
    over budget_ms), deadline_misses (calls over period_ms). clipped (= max_limit_excess,
    the name ``quadmj.verdict`` reads): the largest input bound excess the controller
    asked before projecting it away [N]. qp: the back end."""

    qp: str
    budget_ms: float
    period_ms: float
    solve_time_ms: list = dataclasses.field(default_factory=list)
    qp_time_ms: list = dataclasses.field(default_factory=list)
    qp_cpu_ms: list = dataclasses.field(default_factory=list)
    call_time_ms: list = dataclasses.field(default_factory=list)
    iterations: list = dataclasses.field(default_factory=list)
    status: list = dataclasses.field(default_factory=list)
    slack_max: list = dataclasses.field(default_factory=list)
    failures: list = dataclasses.field(default_factory=list)
    fallbacks: int = 0
    budget_overruns: int = 0
    deadline_misses: int = 0
    clipped: float = 0.0
    max_limit_excess: float = 0.0

    def __getitem__(self, key: str):
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))


def make_backend(problem: MPCProblem, *, time_limit_ms: float | None = None) -> QPBackend:
    """The QP back end named by ``problem.settings.qp``."""
    qp = problem.settings.qp
    if problem.settings.relinearize:
        from .rti import RTIBackend

        return RTIBackend(problem, time_limit_ms=time_limit_ms)
    if qp == "daqp":
        from .daqp_backend import DAQPBackend

        return DAQPBackend(problem, time_limit_ms=time_limit_ms)
    from .osqp_backend import OSQPBackend

    return OSQPBackend(problem, time_limit_ms=time_limit_ms)


class MPCController:
    """MPC tracking controller (module docstring); ``backend`` is its QP back end."""

    def __init__(self, design: TrackingDesign, settings: MPCSettings | None = None) -> None:
        self.design = design
        self.settings = s = settings or MPCSettings()
        if design.steps < s.horizon:
            raise InputError(
                f"the design has {design.steps} steps, fewer than the horizon {s.horizon}"
            )
        self.problem = MPCProblem(design, s)
        self.N = s.horizon
        self.rotor_max = self.problem.rotor_max
        self.name = "mpc"
        self.budget_ms = s.budget_for(design.dt)
        self.backend = make_backend(self.problem, time_limit_ms=self.budget_ms)
        for t in range(min(2, self.problem.last + 1)):  # warm-up: compiled kernels, setup
            self.backend.update(t, np.zeros(design.ne))
            self.backend.solve()
        self.reset()

    def reset(self) -> None:
        self.z = np.zeros(2)
        self._plan: tuple[int, np.ndarray] | None = None  # (step, du [N, 2]) of the last good QP
        self.backend.reset()
        self.stats = MPCStats(
            qp=self.backend.name, budget_ms=self.budget_ms, period_ms=1e3 * self.design.dt
        )

    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, float]:
        """u [2] projected onto the hard input bounds, and the excess [N] (MPCProblem)."""
        return self.problem.saturate(u)

    def solve_qp(self, t: int, e0: np.ndarray) -> tuple[QPSolution, float]:
        """The QP of step t (clamped to the last full horizon) for the error e0: the
        solution and the wall time of update + solve [ms] (its thread CPU time, which
        leaves out preemption by other processes, is in ``last_qp_cpu_ms``)."""
        k = min(t, self.problem.last)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        self.backend.update(k, e0)
        sol = self.backend.solve()
        wall = 1e3 * (time.perf_counter() - t0)
        self.last_qp_cpu_ms = 1e3 * (time.thread_time() - c0)
        return sol, wall

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        d, st = self.design, self.stats
        k = min(t, self.problem.last)
        e0 = d.error(t, x, self.z)
        sol, qp_ms = self.solve_qp(t, e0)
        st.solve_time_ms.append(sol.solve_time_ms)
        st.qp_time_ms.append(qp_ms)
        st.qp_cpu_ms.append(self.last_qp_cpu_ms)
        st.iterations.append(sol.iterations)
        st.status.append(sol.status)
        st.slack_max.append(sol.slack_max)
        late = qp_ms > self.budget_ms
        if late:
            st.budget_overruns += 1
        if not sol.ok:
            st.failures.append((t, sol.status))
        if sol.ok and not late:
            self._plan = (t, sol.du)
            u = d.u_ref[k] + sol.du[0]
        else:
            st.fallbacks += 1
            if self._plan is not None and t - self._plan[0] < self.N:
                t_plan, du_plan = self._plan
                u = d.u_ref[k] + du_plan[t - t_plan]
            else:
                self._plan = None
                u = d.u_ref[k] + d.K[k] @ e0
        u, excess = self.problem.saturate(u)
        st.clipped = st.max_limit_excess = max(st.clipped, excess)
        if d.integral:
            self.z = d.integrate(t, x, self.z)
        call_ms = 1e3 * (time.perf_counter() - t0)
        st.call_time_ms.append(call_ms)
        if call_ms > st.period_ms:
            st.deadline_misses += 1
        return u
