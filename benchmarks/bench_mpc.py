"""Benchmark of the real-time MPC (issue #9): QP back ends, the same QPs across solvers,
the condensing, the closed loop.

  python benchmarks/bench_mpc.py                  # short envelope, all tables (~5 min)
  python benchmarks/bench_mpc.py --envelope full  # every scenario of benchmarks/envelope.py
  python benchmarks/bench_mpc.py --only envelope --envelope offsets --envelope-repeats 3 --qp daqp

Tables (task 2, 30 s, MuJoCo with rotor limits, default MPC settings but the back end):
1. Per scenario and back end: the QP time per step (update + solve, wall clock) p50 /
   p99 / max, the solver's own solve time, deadline misses (calls > dt), budget overruns
   (QP > 5 ms), failures, the verdict. DAQP and OSQP are the two ``--qp`` choices.
2. The same QPs for every solver: the (t, e0) of a DAQP closed loop from a hard start,
   each QP solved by DAQP (our back end, with and without the unconstrained check), OSQP
   on the sparse QP (our back end), OSQP / ProxQP / PIQP on the condensed QP (explicit
   slacks, built from ``DAQPBackend.condensed_qp``; condensing not counted for them), and
   cvxpy + OSQP with parameters (DPP; what most Python users would write). Accuracy: the
   largest |du - du_ref| over the plan at every 10th QP, du_ref from the independent
   tight reference of the tests (OSQP, eps 1e-11, polished).
3. The condensing: the recursion per step vs a rebuild vs precomputing every step.
4. The 30 s closed loop wall time (median and spread of repeats) and where it goes.
5. The re-linearized (RTI) MPC against the standard one from hard starts.

The machine is shared (2 cores, several engineers): every timing is a median of repeats
with its spread (min-max over repeats), and tails include preemption by other processes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
sys.path.insert(0, os.path.dirname(__file__))

from envelope import gust_cases, offset_corners, plant_corners
from mpc_reference import reference_plan

from quadmj.mpc import DAQPSettings, MPCController, MPCProblem, MPCSettings
from quadmj.mpc.condense import Condenser, condense, condense_plain
from quadmj.mpc.daqp_backend import DAQPBackend
from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.sim import MujocoPlant, Scenario, run_closed_loop
from quadmj.tasks import get_task
from quadmj.tracking import LQRController

SHORT = (
    "nominal",
    "drone_inertia=2",
    "actuator_lag=0.03",
    "wind=3",
    "alpha0=+1",
    "vx0=+1.5",
    "alpha+1,theta+0.4,vx+1.5,vy+1.5",
    "alpha-1,theta+0.4,vx-1.5,vy+1.5",
)
BACKENDS = {"daqp": dict(qp="daqp"), "osqp": dict(qp="osqp")}


def pct(values) -> str:
    a = np.asarray(values, float)
    return f"{np.percentile(a, 50):.3f} / {np.percentile(a, 99):.3f} / {a.max():.2f}"


# -- 1. envelope --------------------------------------------------------------------------
def envelope_table(task, which: str, repeats: int = 1, backends=tuple(BACKENDS)) -> None:
    cases = plant_corners() + offset_corners() + gust_cases()
    if which == "short":
        cases = [c for c in cases if c[0] in SHORT]
    elif which == "offsets":  # the single initial offsets of #8
        cases = [c for c in offset_corners() if "," not in c[0]]
    print("\n## 1. Per scenario: QP time per step [ms] p50 / p99 / max (task 2, MuJoCo)\n")
    if repeats > 1:
        print(f"(each scenario {repeats} times in turn; medians of the runs' p50 / p99 / max, "
              "and every run's p99)\n")  # fmt: skip
    print(
        "| scenario | qp | QP step (update + solve) | same, CPU time | solver's own | call "
        "| deadline misses | budget overruns | failures | verdict | loop [s] |"
        + (" p99 of each run |" if repeats > 1 else "")
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if repeats > 1 else ""))
    for name in backends:
        kw = BACKENDS[name]
        prepared = prepare(task, TrackSettings(controller="mpc", ics=(), mpc=MPCSettings(**kw)))
        runs = {label: [] for label, _ in cases}
        for _ in range(repeats):
            for label, scenario in cases:
                runs[label].append(simulate(prepared, scenario))
        for label, _ in cases:
            rs = runs[label]
            st = [r.closed_loop.controller_stats for r in rs]
            keys = ("qp_time_ms", "qp_cpu_ms", "solve_time_ms", "call_time_ms")
            cols = [pct_median([s[k] for s in st]) for k in keys]
            counts = [
                sum(s["deadline_misses"] for s in st),
                sum(s["budget_overruns"] for s in st),
                sum(len(s["failures"]) for s in st),
            ]
            verdicts = ",".join(sorted({r.verdict.verdict for r in rs}))
            wall = statistics.median(r.closed_loop.wall_time_s for r in rs)
            each = ", ".join(f"{np.percentile(s['qp_time_ms'], 99):.3f}" for s in st)
            print(
                f"| {label} | {name} | " + " | ".join(cols) + " | "
                + " | ".join(str(c) for c in counts)
                + f" | {verdicts} | {wall:.2f} |" + (f" {each} |" if repeats > 1 else ""),
                flush=True,
            )  # fmt: skip


def pct_median(series) -> str:
    """Median over runs of each run's p50 / p99 / max."""
    a = [np.asarray(v, float) for v in series]
    p50 = statistics.median(np.percentile(v, 50) for v in a)
    p99 = statistics.median(np.percentile(v, 99) for v in a)
    top = statistics.median(v.max() for v in a)
    return f"{p50:.3f} / {p99:.3f} / {top:.2f}"


# -- 2. the same QPs ----------------------------------------------------------------------
def record_qps(prepared, scenario):
    """(t, e0) of every QP of a DAQP closed loop."""
    r = simulate(prepared, scenario)
    cl = r.closed_loop
    d = prepared.design
    z = np.zeros(2)
    out = []
    for t in range(len(cl.u)):
        out.append((t, d.error(t, cl.x_meas[t], z)))
        z = d.integrate(t, cl.x_meas[t], z)
    return out


class _Condensed:
    """A solver of the condensed QP with explicit slacks x = [V; s] (n = 2N + m):
    min 1/2 x' P x + c' x, [G I] x >= lo, [G -I] x <= hi, box v_lo <= V <= v_hi, s >= 0."""

    def data(self, q):
        nv, m = len(q.f), len(q.lo)
        P = np.zeros((nv + m, nv + m))
        P[:nv, :nv] = q.H
        P[nv:, nv:] = q.rho2 * np.eye(m)
        c = np.r_[q.f, q.rho * np.ones(m)]
        C = np.block([[q.G, np.eye(m)], [q.G, -np.eye(m)]])
        lo = np.r_[q.lo, np.full(m, -np.inf)]
        hi = np.r_[np.full(m, np.inf), q.hi]
        xl = np.r_[q.v_lo, np.zeros(m)]
        xu = np.r_[q.v_hi, np.full(m, np.inf)]
        return P, c, C, lo, hi, xl, xu


class OSQPCondensed(_Condensed):
    name = "OSQP, condensed QP (explicit slacks)"

    def __init__(self):
        self.solver = None

    def solve(self, q):
        import osqp
        import scipy.sparse as sp

        P, c, C, lo, hi, xl, xu = self.data(q)
        n = len(c)
        A = np.vstack([C, np.eye(n)])
        l, u = np.r_[lo, xl], np.r_[hi, xu]
        t0 = time.perf_counter()
        if self.solver is None:  # dense patterns (every entry a slot): values update only
            pat_P = sp.csc_matrix(np.triu(np.ones_like(P)))
            pat_A = sp.csc_matrix(np.ones_like(A))
            self.iP = (pat_P.indices, np.repeat(np.arange(n), np.diff(pat_P.indptr)))
            self.iA = (pat_A.indices, np.repeat(np.arange(n), np.diff(pat_A.indptr)))
            pat_P.data[:] = P[self.iP]
            pat_A.data[:] = A[self.iA]
            self.solver = osqp.OSQP()
            self.solver.setup(pat_P, c, pat_A, l, u, verbose=False, eps_abs=1e-5, eps_rel=1e-5,
                              check_dualgap=False, polishing=False)  # fmt: skip
            t0 = time.perf_counter()
        else:
            self.solver.update(Px=P[self.iP], Ax=A[self.iA], q=c, l=l, u=u)
        res = self.solver.solve(raise_error=False)
        wall = 1e3 * (time.perf_counter() - t0)
        return res.x[: len(q.f)], wall, 1e3 * res.info.solve_time, res.info.status


class ProxQP(_Condensed):
    name = "ProxQP (proxsuite), condensed QP, dense"

    def __init__(self):
        self.qp = None

    def solve(self, q):
        import proxsuite

        P, c, C, lo, hi, xl, xu = self.data(q)
        big = 1e20
        lo, hi = np.clip(lo, -big, big), np.clip(hi, -big, big)
        xl, xu = np.clip(xl, -big, big), np.clip(xu, -big, big)
        t0 = time.perf_counter()
        if self.qp is None:
            self.qp = proxsuite.proxqp.dense.QP(len(c), 0, len(lo), True)
            self.qp.settings.eps_abs = 1e-6
            self.qp.settings.eps_rel = 0.0
            self.qp.settings.compute_timings = True
            self.qp.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            )
            self.qp.init(P, c, None, None, C, lo, hi, xl, xu)
        else:
            self.qp.update(H=P, g=c, C=C, l=lo, u=hi, l_box=xl, u_box=xu)
        self.qp.solve()
        wall = 1e3 * (time.perf_counter() - t0)
        info = self.qp.results.info
        return (self.qp.results.x[: len(q.f)], wall, 1e-3 * info.run_time, str(info.status))


class PIQP(_Condensed):
    name = "PIQP, condensed QP, dense"

    def __init__(self):
        self.solver = None

    def solve(self, q):
        import piqp

        P, c, C, lo, hi, xl, xu = self.data(q)
        C = np.asfortranarray(C)
        P = np.asfortranarray(P)
        t0 = time.perf_counter()
        if self.solver is None:
            self.solver = piqp.DenseSolver()
            self.solver.settings.eps_abs = 1e-6
            self.solver.settings.eps_rel = 0.0
            self.solver.settings.compute_timings = True
            self.solver.setup(P, c, None, None, C, lo, hi, xl, xu)
        else:
            self.solver.update(P=P, c=c, G=C, h_l=lo, h_u=hi, x_l=xl, x_u=xu)
        status = self.solver.solve()
        wall = 1e3 * (time.perf_counter() - t0)
        res = self.solver.result
        return res.x[: len(q.f)], wall, 1e3 * res.info.run_time, str(status)


class CvxpyOSQP:
    """The sparse QP written in cvxpy with parameters (DPP), solved by OSQP each step."""

    name = "cvxpy + OSQP, sparse QP (parameters, warm start)"

    def __init__(self, problem: MPCProblem):
        import cvxpy as cp

        p = self.p = problem
        N, ne, nb = p.N, p.ne, p.nb
        self.E = cp.Variable((N + 1, ne))
        self.DU = cp.Variable((N, 2))
        self.S = cp.Variable((N, nb), nonneg=True)
        self.e0 = cp.Parameter(ne)
        self.A = [cp.Parameter((ne, ne)) for _ in range(N)]
        self.B = [cp.Parameter((ne, 2)) for _ in range(N)]
        self.LP = cp.Parameter((ne, ne))
        self.vlo, self.vhi = cp.Parameter((N, 2)), cp.Parameter((N, 2))
        self.xlo, self.xhi = cp.Parameter((N, nb)), cp.Parameter((N, nb))
        Qh = np.linalg.cholesky(p.Q + 1e-12 * np.eye(ne)).T
        Rh = np.linalg.cholesky(p.R).T
        cost, cons = 0, [self.E[0] == self.e0]
        for k in range(N):
            if k > 0:
                cost += 0.5 * cp.sum_squares(Qh @ self.E[k])
            cost += 0.5 * cp.sum_squares(Rh @ self.DU[k])
            cons += [self.E[k + 1] == self.A[k] @ self.E[k] + self.B[k] @ self.DU[k]]
            v = p.S @ self.DU[k]
            cons += [v >= self.vlo[k], v <= self.vhi[k]]
            xb = self.E[k + 1][p.bounded]
            cons += [xb + self.S[k] >= self.xlo[k], xb - self.S[k] <= self.xhi[k]]
        cost += 0.5 * cp.sum_squares(self.LP @ self.E[N])
        cost += p.rho * cp.sum(self.S) + 0.5 * p.rho2 * cp.sum_squares(self.S)
        self.prob = cp.Problem(cp.Minimize(cost), cons)

    def solve(self, t, e0):
        import cvxpy as cp

        p, N = self.p, self.p.N
        t0 = time.perf_counter()
        self.e0.value = e0
        for k in range(N):
            self.A[k].value = p.A[t + k]
            self.B[k].value = p.B[t + k]
        self.LP.value = np.linalg.cholesky(p.terminal[t + N]).T
        self.vlo.value, self.vhi.value = p.v_lo[t : t + N], p.v_hi[t : t + N]
        self.xlo.value, self.xhi.value = p.dx_lo[t + 1 : t + N + 1], p.dx_hi[t + 1 : t + N + 1]
        self.prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-5, eps_rel=1e-5)
        wall = 1e3 * (time.perf_counter() - t0)
        own = 1e3 * (self.prob.solver_stats.solve_time or float("nan"))
        return self.DU.value, wall, own, self.prob.status


def same_qps_table(
    task, scenario_label: str, cvxpy_steps: int, tight_every: int, save: str | None = None
) -> None:
    cases = dict(plant_corners() + offset_corners())
    scenario = cases[scenario_label]
    settings = MPCSettings()
    prepared = prepare(task, TrackSettings(controller="mpc", ics=(), mpc=settings))
    qps = record_qps(prepared, scenario)
    if save:
        np.savez(save, t=np.array([t for t, _ in qps]), e0=np.array([e for _, e in qps]))
    d = prepared.design
    problem = MPCProblem(d, settings)
    print(
        f"\n## 2. The same {len(qps)} QPs (the DAQP closed loop from {scenario_label}), "
        "time per QP [ms] p50 / p99 / max\n"
    )
    print(
        "| solver | wall (update + solve) | same, CPU time | solver's own | failed "
        "| max du error vs tight QP |"
    )
    print("|---|---|---|---|---|---|")
    refs = {}
    for t, e0 in qps[::tight_every]:
        k = min(t, problem.last)
        ref = reference_plan(d, settings, k, e0, rotor_max=problem.rotor_max, strict=False)
        if ref is not None:  # the reference's polish succeeded
            refs[t] = ref[0]

    def row(name, sols):
        walls = [s[1] for s in sols.values()]
        cpus = [s[5] for s in sols.values()]
        owns = [s[2] for s in sols.values()]
        bad = sum(1 for s in sols.values() if not s[4])
        errs = {
            t: float(np.max(np.abs(sols[t][0] - refs[t]))) for t in refs if t in sols and sols[t][4]
        }
        err = max(errs.values(), default=float("nan"))
        worst = max(errs, key=errs.get) if errs else None
        name = f"{name} (worst at step {worst})" if err > 1e-6 else name
        print(
            f"| {name} | {pct(walls)} | {pct(cpus)} | {pct(owns)} | {bad} | {err:.1e} |",
            flush=True,
        )

    for name, kw in (
        ("DAQP, condensed (our back end, default)", dict(qp="daqp")),
        (
            "DAQP, condensed, no unconstrained check",
            dict(qp="daqp", daqp=DAQPSettings(unconstrained_check=False)),
        ),
        ("OSQP, sparse (our back end)", dict(qp="osqp")),
    ):
        ctrl = MPCController(d, MPCSettings(**kw, budget_ms=np.inf))
        sols = {}
        for t, e0 in qps:
            sol, wall = ctrl.solve_qp(t, e0)
            sols[t] = (sol.du, wall, sol.solve_time_ms, sol.status, sol.ok, ctrl.last_qp_cpu_ms)
        row(name, sols)
    print(f"\n(accuracy over the {len(refs)} reference QPs that OSQP solved)\n")
    gen = DAQPBackend(problem)
    cqps = [(t, gen.condensed_qp(min(t, problem.last), e0)) for t, e0 in qps]
    S_inv = problem.S_inv
    for solver in (OSQPCondensed(), ProxQP(), PIQP()):
        sols = {}
        for t, q in cqps:
            c0 = time.thread_time()
            V, wall, own, status = solver.solve(q)
            cpu = 1e3 * (time.thread_time() - c0)
            ok = V is not None and np.all(np.isfinite(V)) and "solved" in status.lower()
            du = V.reshape(-1, 2) @ S_inv.T if ok else None
            sols[t] = (du, wall, own, status, ok, cpu)
        row(solver.name, sols)
    cv = CvxpyOSQP(problem)
    sols = {}
    t0 = time.perf_counter()
    for t, e0 in qps[:cvxpy_steps]:
        k = min(t, problem.last)
        c0 = time.thread_time()
        du, wall, own, status = cv.solve(k, e0)
        cpu = 1e3 * (time.thread_time() - c0)
        sols[t] = (du, wall, own, status, status.startswith("optimal"), cpu)
    first = sols[qps[0][0]][1]
    rest = {t: s for t, s in sols.items() if t != qps[0][0]}
    row(f"{cv.name}, first {cvxpy_steps} QPs (first solve {first:.0f} ms excluded)", rest)
    print(f"\n(cvxpy's {cvxpy_steps} solves took {time.perf_counter() - t0:.1f} s in all)")


# -- 3. condensing ------------------------------------------------------------------------
def condensing_table(task) -> None:
    prepared = prepare(task, TrackSettings(controller="mpc", ics=()))
    p = MPCProblem(prepared.design, MPCSettings())
    args = (p.A, p.B, p.S_inv, p.Q, p.R, p.terminal, p.bounded, p.N)
    c = Condenser(*args)
    c.at(0)
    c.at(1)
    steps = []
    for t in range(2, p.last + 1):
        t0 = time.perf_counter()
        c.at(t)
        steps.append(1e3 * (time.perf_counter() - t0))
    e0 = np.full(p.ne, 0.01)
    lin = []
    for _ in range(2000):
        t0 = time.perf_counter()
        c.linear_terms(e0)
        lin.append(1e3 * (time.perf_counter() - t0))
    H = condense_plain(*args, t=p.last)[0]
    drift = float(np.max(np.abs(c.H - H)) / np.max(np.abs(H)))
    rebuild = []
    for t in range(0, 200, 10):
        t0 = time.perf_counter()
        c.at(t + 5)  # a jump: a rebuild
        rebuild.append(1e3 * (time.perf_counter() - t0))
        c.at(t + 6)
    t0 = time.perf_counter()
    batched = condense(*args, nt=p.last + 1)
    pre = time.perf_counter() - t0
    print("\n## 3. Condensing along the time-varying linearization (N = 20, 3000 steps)\n")
    print("| method | time | memory |")
    print("|---|---|---|")
    nbytes = c.H.nbytes + c.Gam.nbytes
    print(f"| recursion t -> t+1 (H, Gam), per step | {pct(steps)} ms | {nbytes} B |")
    print(f"| e0 terms (free response, f), per step | {pct(lin)} ms | - |")
    print(f"| rebuild at one step (numpy) | {pct(rebuild)} ms | - |")
    print(
        f"| precompute every step (batched BLAS) | {pre:.2f} s once | "
        f"{batched.nbytes / 1e6:.0f} MB |"
    )
    print(f"\nrecursion after {p.last} steps vs plain products: max |dH| / max |H| = {drift:.1e}")


# -- 4. closed loop -----------------------------------------------------------------------
def closed_loop_table(task, repeats: int) -> None:
    prepared = prepare(task, TrackSettings(controller="mpc", ics=()))
    d = prepared.design
    x_opt, u_opt = prepared.optimization.x, prepared.optimization.u
    x0 = Scenario().initial_state(x_opt[0])
    print(f"\n## 4. The 30 s closed loop in MuJoCo (median [min-max] of {repeats})\n")
    print("| controller | loop wall [s] | controller calls [s] | of which QP [s] | rest [s] |")
    print("|---|---|---|---|---|")
    for name, make in (
        ("LQR", lambda: LQRController(d)),
        ("MPC, DAQP", lambda: MPCController(d, MPCSettings(qp="daqp"))),
        ("MPC, OSQP", lambda: MPCController(d, MPCSettings(qp="osqp"))),
    ):
        walls, calls, qps = [], [], []
        for _ in range(repeats):
            ctrl = make()
            cl = run_closed_loop(MujocoPlant(dt=task.dt), ctrl, x0=x0, x_opt=x_opt, u_opt=u_opt)
            walls.append(cl.wall_time_s)
            st = cl.controller_stats
            calls.append(1e-3 * sum(st.get("call_time_ms", [0.0])))
            qps.append(1e-3 * sum(st.get("qp_time_ms", [0.0])))

        def med(v):
            return f"{statistics.median(v):.3f} [{min(v):.3f}-{max(v):.3f}]"

        rest = [w - c for w, c in zip(walls, calls)]
        calls_txt = med(calls) if calls[0] > 0 else "n/a"
        qp_txt = med(qps) if qps[0] > 0 else "n/a"
        print(f"| {name} | {med(walls)} | {calls_txt} | {qp_txt} | {med(rest)} |", flush=True)


# -- 5. RTI ------------------------------------------------------------------------------
RTI_CASES = ("nominal", "alpha0=+1", "alpha0=-1", "vx0=+1.5", "alpha-1,theta+0.4,vx-1.5,vy+1.5")


def rti_table(task) -> None:
    cases = dict(plant_corners() + offset_corners())
    print("\n## 5. Re-linearized (RTI) vs standard MPC, DAQP, no budget (each QP used)\n")
    print(
        "| start | MPC | verdict | max error [mm] | max error after 5 s [mm] | "
        "QP step p50 / p99 / max [ms] |"
    )
    print("|---|---|---|---|---|---|")
    for rl in (False, True):
        mpc = MPCSettings(relinearize=rl, budget_ms=np.inf)
        prepared = prepare(task, TrackSettings(controller="mpc", ics=(), mpc=mpc))
        for label in RTI_CASES:
            r = simulate(prepared, cases[label])
            cl, st = r.closed_loop, r.closed_loop.controller_stats
            pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
            late = pos[cl.t >= 5.0]
            late_txt = f"{1e3 * late.max():.2f}" if late.size else "-"
            print(
                f"| {label} | {'RTI' if rl else 'standard'} | {r.verdict.verdict} | "
                f"{1e3 * pos.max():.0f} | {late_txt} | {pct(st['qp_time_ms'])} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envelope", choices=("short", "full", "offsets", "none"), default="short")
    ap.add_argument("--envelope-repeats", type=int, default=1, help="runs per scenario")
    ap.add_argument("--qp", choices=("daqp", "osqp", "both"), default="both")
    ap.add_argument("--qps-from", default="alpha+1,theta+0.4,vx+1.5,vy+1.5")
    ap.add_argument("--cvxpy-steps", type=int, default=300)
    ap.add_argument("--tight-every", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--save-qps", metavar="FILE.npz", help="save table 2's (t, e0)")
    ap.add_argument(
        "--only", choices=("envelope", "same", "condense", "loop", "rti"), action="append"
    )
    args = ap.parse_args()
    task = get_task("2")
    only = set(args.only or ("envelope", "same", "condense", "loop", "rti"))
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores)")
    if "envelope" in only and args.envelope != "none":
        backends = tuple(BACKENDS) if args.qp == "both" else (args.qp,)
        envelope_table(task, args.envelope, args.envelope_repeats, backends)
    if "same" in only:
        same_qps_table(task, args.qps_from, args.cvxpy_steps, args.tight_every, args.save_qps)
    if "condense" in only:
        condensing_table(task)
    if "loop" in only:
        closed_loop_table(task, args.repeats)
    if "rti" in only:
        rti_table(task)
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
