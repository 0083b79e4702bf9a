"""Benchmark of trajectory generation (the regularized Newton method).

  python benchmarks/bench_newton.py                 # all tables (about a minute)
  python benchmarks/bench_newton.py --quick         # fewer repeats, no 10^5 horizon
  python benchmarks/bench_newton.py --only casadi   # one table (tasks, riccati, casadi,
                                                    # cold, horizon)

The machine may be shared: every figure is a median of repeats, and the tables that
compare two things interleave them.

Tables:
1. per task (1, 2, doubles), both methods: iterations, cost, warm solve time (median of
   repeats, in-process, numba kernels loaded), time per iteration, and the first call in
   a fresh process (import + problem + first solve, numba cache warm);
2. one Riccati pass on task 2 (2999 stages): the structured 8x2 kernel (skips the zeros of
   A - I and B) against the generic dense kernel, interleaved;
3. CasADi + IPOPT on the same problems (Euler steps as equality constraints, exact
   Hessian), in the same process, interleaved with Newton; skipped when casadi is absent
   (``pip install casadi``);
4. the first call in a fresh process with an empty numba cache (compiles every kernel);
5. horizon scaling on task 2's weights: 10^3, 10^4, 10^5 steps at dt = 0.01 s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from quadmj import lqr
from quadmj.discrete import _quad_riccati_into
from quadmj.newton import solve
from quadmj.tasks import get_task

FRESH = """
import time, json
t0 = time.perf_counter()
from quadmj.newton import solve
from quadmj.runs import solve_task
from quadmj.tasks import get_task
t1 = time.perf_counter()
problem, res = solve_task(get_task({task!r}))
t2 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "first_solve_s": t2 - t1, "total_s": t2 - t0,
                   "solve_time_s": res.solve_time_s, "cost": res.cost}}))
"""


def fresh_process(task: str, cache_dir: str | None = None) -> dict:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", FRESH.format(task=task)],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    out = json.loads(proc.stdout)
    out["process_s"] = time.perf_counter() - t0
    return out


def median_fresh(task: str, repeats: int) -> dict:
    runs = [fresh_process(task) for _ in range(repeats)]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def warm(task, repeats: int) -> tuple[float, object, float]:
    """Median wall time of ``repeats`` solves, the last result, and the median CPU time of
    this thread per solve (a shared machine inflates the wall time much more than that)."""
    p = task.problem()
    solve(p.model, p.cost, p.x0, p.U0, task.newton)  # kernels loaded, caches warm
    times, cpu = [], []
    for _ in range(repeats):
        c0 = time.thread_time()
        res = solve(p.model, p.cost, p.x0, p.U0, task.newton)
        cpu.append(time.thread_time() - c0)
        times.append(res.solve_time_s)
    return statistics.median(times), res, statistics.median(cpu)


def riccati_table(repeats: int) -> None:
    problem = get_task("2").problem()
    model, cost = problem.model, problem.cost
    X = model.rollout(problem.x0, problem.U0)
    A, B = model.linearize(X, problem.U0)
    q, r, qT = cost.gradients(X, problem.U0)
    T = len(problem.U0)
    out = [np.empty((T, 2, 8)), np.empty((T, 2)), np.empty((T + 1, 8, 8)), np.empty((T + 1, 8))]
    Q1, R1, S1 = cost.Q[None], cost.R[None], np.zeros((1, 2, 8))

    def own(A, B, dk, dj, bk, bj, *rest):  # the structure is compiled into it
        return model.riccati_into(A, B, *rest)

    def loop(A, B, dk, dj, bk, bj, *rest):  # the loop form with the structure as constants
        return _quad_riccati_into(A, B, *rest)

    kernels = {
        "the quadrotor's own (generated straight-line code; quadmj default)": (
            own,
            model.structure,
        ),
        "the quadrotor's loop form (structure as constants)": (loop, model.structure),
        "8x2 on index arrays (skips the zeros of A - I and B)": (
            lqr.riccati_into_8x2,
            model.structure,
        ),
        "generic, dense (every entry)": (lqr.riccati_into, lqr.Structure.dense(8, 2)),
    }
    times: dict[str, list[float]] = {k: [] for k in kernels}
    for kernel, st in kernels.values():
        kernel(A, B, *st, Q1, R1, S1, q, r, cost.QT, qT, *out)
    for _ in range(repeats):
        for name, (kernel, st) in kernels.items():
            t0 = time.perf_counter()
            kernel(A, B, *st, Q1, R1, S1, q, r, cost.QT, qT, *out)
            times[name].append(time.perf_counter() - t0)
    print("| Riccati kernel | one pass, 2999 stages [ms] |")
    print("|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {statistics.median(ts) * 1e3:.2f} |")


def casadi_solver(task):
    """IPOPT on the task's problem: Euler steps as equality constraints (simultaneous)."""
    import casadi as ca

    problem = task.problem()
    p = task.params
    cost, TT = problem.cost, task.TT
    x, u = ca.SX.sym("x", 8), ca.SX.sym("u", 2)
    rho = p.m / p.M
    st, ct, sa, ca_ = ca.sin(x[3]), ca.cos(x[3]), ca.sin(x[2]), ca.cos(x[2])
    phi = 2 * x[2] - x[3]
    g4 = st + 0.5 * rho * (st - ca.sin(phi))
    g5 = ct + 0.5 * rho * (ct - ca.cos(phi))
    S, w = p.M + p.m, x[6]
    f = ca.vertcat(
        x[4],
        x[5],
        x[6],
        x[7],
        (p.m * p.L * w * w * sa - u[0] * g4) / S,
        (-p.m * p.L * w * w * ca_ + u[0] * g5 - S * p.g) / S,
        -u[0] * ca.sin(x[2] - x[3]) / (p.M * p.L),
        p.l * u[1] / p.J,
    )
    F = ca.Function("F", [x, u], [x + task.dt * f]).map(TT - 1)
    Xv, Uv = ca.MX.sym("X", 8, TT), ca.MX.sym("U", 2, TT - 1)
    ex = Xv - problem.reference.x.T
    eu = Uv - problem.reference.u.T
    J = 0.5 * (
        ca.sum2(ca.sum1(ex[:, :-1] * ca.mtimes(cost.Q, ex[:, :-1])))
        + ca.sum2(ca.sum1(eu * ca.mtimes(cost.R, eu)))
        + ca.mtimes(ex[:, -1].T, ca.mtimes(cost.QT, ex[:, -1]))
    )
    g = ca.vertcat(ca.vec(Xv[:, 0] - problem.x0), ca.vec(Xv[:, 1:] - F(Xv[:, :-1], Uv)))
    z = ca.vertcat(ca.vec(Xv), ca.vec(Uv))
    opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-10, "ipopt.sb": "yes"}
    solver = ca.nlpsol("ipopt", "ipopt", {"x": z, "f": J, "g": g}, opts)
    X0 = problem.model.rollout(problem.x0, problem.U0)
    z0 = np.concatenate([X0.T.ravel(order="F"), problem.U0.T.ravel(order="F")])

    def run():
        t0, c0 = time.perf_counter(), time.process_time()
        sol = solver(x0=z0, lbg=0, ubg=0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        return wall, cpu, float(sol["f"]), solver.stats()["return_status"]

    return run


def casadi_table(repeats: int) -> None:
    try:
        import casadi  # noqa: F401
    except ImportError:
        print("casadi is not installed (pip install casadi): table skipped")
        return
    print(
        "| task | Newton wall / CPU [ms] | CasADi + IPOPT wall / CPU [ms] | ratio wall / CPU "
        "| Newton cost | IPOPT cost |"
    )
    print("|---|---|---|---|---|---|")
    for name in ("1", "2"):
        task = get_task(name)
        ipopt = casadi_solver(task)
        ipopt()
        p = task.problem()
        solve(p.model, p.cost, p.x0, p.U0, task.newton)
        tn, cn, ti, ci = [], [], [], []
        for _ in range(repeats):
            c0 = time.process_time()
            res = solve(p.model, p.cost, p.x0, p.U0, task.newton)
            cn.append(time.process_time() - c0)
            tn.append(res.solve_time_s)
            wall, cpu, J, status = ipopt()
            ti.append(wall)
            ci.append(cpu)
        n, i = statistics.median(tn), statistics.median(ti)
        nc, ic = statistics.median(cn), statistics.median(ci)
        print(
            f"| {name} | {n * 1e3:.1f} / {nc * 1e3:.1f} | {i * 1e3:.0f} / {ic * 1e3:.0f} "
            f"({status}) | {i / n:.0f}x / {ic / nc:.0f}x | {res.cost:.10g} | {J:.10g} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=TABLES, help="run one table")
    args = ap.parse_args()
    repeats = 5 if args.quick else 20
    tables = [args.only] if args.only else list(TABLES)
    for name in tables:
        TABLES[name](args, repeats)


def tasks_table(args, repeats: int) -> None:

    print("## Newton per task (warm = median of", repeats, "solves in one process)\n")
    print(
        "| task | method | iterations | cost | warm solve [ms] | CPU [ms] | per iteration [ms] "
        "| fresh process: import + first solve [s] (first solve - warm [ms]) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in ("1", "2", "doubles"):
        for method in ("regularized", "exact"):
            task = get_task(name, {"newton.method": method})
            t, res, cpu = warm(task, repeats)
            fresh = median_fresh(name, 3 if args.quick else 5) if method == "regularized" else None
            fresh_txt = (
                f"{fresh['import_s']:.2f} + {fresh['first_solve_s']:.3f} "
                f"({(fresh['first_solve_s'] - t) * 1e3:+.0f})"
                if fresh
                else ""
            )
            print(
                f"| {name} | {method} | {res.iterations} | {res.cost:.10g} | {t * 1e3:.1f} | "
                f"{cpu * 1e3:.1f} | {t / max(len(res.log), 1) * 1e3:.2f} | {fresh_txt} |"
            )


def riccati_section(args, repeats: int) -> None:
    print("\n## One Riccati pass (task 2, median of", 4 * repeats, "interleaved)\n")
    riccati_table(4 * repeats)


def casadi_section(args, repeats: int) -> None:
    n = 3 if args.quick else 9
    print("\n## CasADi + IPOPT in the same process (median of", n, "interleaved)\n")
    casadi_table(n)


def cold_section(args, repeats: int) -> None:
    print("\n## First call with an empty numba cache (compiles every kernel)\n")
    with tempfile.TemporaryDirectory() as cache:
        cold = fresh_process("2", cache_dir=cache)
    print(
        f"task 2: import {cold['import_s']:.2f} s + first solve {cold['first_solve_s']:.2f} s "
        f"(process {cold['process_s']:.2f} s)"
    )


def horizon_section(args, repeats: int) -> None:
    print("\n## Horizon scaling (task 2 weights, dt = 0.01 s; the horizon is lengthened)\n")
    print(
        "| steps | iterations | solve [ms] | per iteration [ms] | per iteration per step [us] "
        "| CPU per iteration per step [us] |"
    )
    print("|---|---|---|---|---|---|")
    sizes = (1_000, 10_000) if args.quick else (1_000, 10_000, 100_000)
    for TT in sizes:
        task = get_task("2", {"duration": TT * 0.01})
        t, res, cpu = warm(task, 3 if TT >= 100_000 else repeats)
        n_dir = max(len(res.log), 1)
        print(
            f"| {TT} | {res.iterations} | {t * 1e3:.1f} | {t / n_dir * 1e3:.2f} | "
            f"{t / n_dir / TT * 1e6:.2f} | {cpu / n_dir / TT * 1e6:.2f} |"
        )


TABLES = {
    "tasks": tasks_table,
    "riccati": riccati_section,
    "casadi": casadi_section,
    "cold": cold_section,
    "horizon": horizon_section,
}

if __name__ == "__main__":
    main()
