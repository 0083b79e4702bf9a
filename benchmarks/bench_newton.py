"""Benchmark of trajectory generation (the regularized Newton method).

  python benchmarks/bench_newton.py            # all tables (about a minute)
  python benchmarks/bench_newton.py --quick    # fewer repeats, no 10^5 horizon

Tables:
1. per task (1, 2, doubles), both methods: iterations, warm solve time (median of
   repeats, in-process, numba kernels compiled), time per iteration, and the first call in
   a fresh process (import + problem + solve, numba cache warm);
2. the first call in a fresh process with an empty numba cache (compilation included);
3. horizon scaling on task 2's weights: 10^3, 10^4, 10^5 steps at dt = 0.01 s.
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

from quadmj.runs import solve_task
from quadmj.tasks import get_task

FRESH = """
import time, json
t0 = time.perf_counter()
from quadmj.runs import solve_task
from quadmj.tasks import get_task
t1 = time.perf_counter()
problem, res = solve_task(get_task({task!r}))
t2 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "first_solve_s": t2 - t1, "total_s": t2 - t0,
                   "cost": res.cost}}))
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


def warm(task, repeats: int) -> tuple[float, object]:
    solve_task(task)  # compile / load kernels
    times = []
    for _ in range(repeats):
        _, res = solve_task(task)
        times.append(res.solve_time_s)
    return statistics.median(times), res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeats = 5 if args.quick else 20

    print("## Newton per task (warm = median of", repeats, "solves in one process)\n")
    print(
        "| task | method | iterations | cost | warm solve [ms] | per iteration [ms] "
        "| fresh process: import + first solve [s] |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in ("1", "2", "doubles"):
        for method in ("regularized", "exact"):
            task = get_task(name, {"newton.method": method})
            t, res = warm(task, repeats)
            fresh = fresh_process(name) if method == "regularized" else None
            fresh_txt = f"{fresh['import_s']:.2f} + {fresh['first_solve_s']:.2f}" if fresh else ""
            print(
                f"| {name} | {method} | {res.iterations} | {res.cost:.10g} | {t * 1e3:.1f} | "
                f"{t / max(len(res.log), 1) * 1e3:.2f} | {fresh_txt} |"
            )

    print("\n## First call with an empty numba cache (compiles every kernel)\n")
    with tempfile.TemporaryDirectory() as cache:
        cold = fresh_process("2", cache_dir=cache)
    print(
        f"task 2: import {cold['import_s']:.2f} s + first solve {cold['first_solve_s']:.2f} s "
        f"(process {cold['process_s']:.2f} s)"
    )

    print("\n## Horizon scaling (task 2 weights, dt = 0.01 s; the horizon is lengthened)\n")
    print("| steps | iterations | solve [ms] | per iteration [ms] | per iteration per step [us] |")
    print("|---|---|---|---|---|")
    sizes = (1_000, 10_000) if args.quick else (1_000, 10_000, 100_000)
    for TT in sizes:
        task = get_task("2", {"duration": TT * 0.01})
        t, res = warm(task, 3 if TT >= 100_000 else repeats)
        n_dir = max(len(res.log), 1)
        print(
            f"| {TT} | {res.iterations} | {t * 1e3:.1f} | {t / n_dir * 1e3:.2f} | "
            f"{t / n_dir / TT * 1e6:.2f} |"
        )


if __name__ == "__main__":
    main()
