"""Campaign throughput: physics-only speed, per-worker LQR throughput, scaling from 1 to
2 workers, and full campaigns on the process pool and on a Dask LocalCluster.

    python benchmarks/bench_campaign.py                       # everything (~10 min)
    python benchmarks/bench_campaign.py --lqr 200 --mpc 40    # smaller campaigns
    python benchmarks/bench_campaign.py --only single,scaling

Every campaign is task 2 (30 s runs, the whole optimal trajectory) with the load mass
drawn in 0.5-1.6 and the rotor lag in 2-30 ms (Latin hypercube; below 1.8 ms RK4 at
5 ms cannot integrate the lag and the variant is refused), rotor limits on. Figures are
medians of ``--repeats`` (physics, single), of two campaigns per worker count (scaling,
run 1, 2, 2, 1 workers) or one campaign each (full); the machine's load average is
printed beside them, since the machine may be shared. Campaign wall times include
starting the executor and shipping the prepared designs; "steady" rates are measured
from the moment every worker has delivered a row (its start-up behind it) to the last
row.

The floors of issue 10: ``--only single`` (per-worker LQR throughput >= 80 % of the
physics-only speed) and ``--only scaling`` (>= 1.8x from 1 to 2 workers, steady rate;
needs two otherwise idle cores).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time


def physics_loop():
    """A bare mj_step loop of models/quadrotor_load.xml over 30 s of simulated time."""
    import mujoco

    from quadmj.twin import default_model_path

    model = mujoco.MjModel.from_xml_path(str(default_model_path()))
    data = mujoco.MjData(model)
    n = round(30.0 / model.opt.timestep)

    def loop() -> float:
        mujoco.mj_resetData(model, data)
        t0 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(model, data)
        return time.perf_counter() - t0

    return loop, n, model.opt.timestep


def campaign(controllers, samples: int):
    from quadmj.campaign.spec import CampaignSpec, parse_axis

    return CampaignSpec(
        task="2",
        controllers=tuple(controllers),
        axes=(parse_axis("load_mass=0.5:1.6"), parse_axis("actuator_lag=0.002:0.03")),
        samples=samples,
        seed=0,
    )


def single_worker(repeats: int, runs: int) -> dict:
    """Physics only and LQR runs (run_one: plant, loop, verdict) in this process,
    interleaved: each repeat times the bare mj_step loop, then ``runs`` LQR runs of task 2
    (nominal plant from the report's start: every run lasts the full 30 s). Wall and CPU
    time (``time.process_time``: on a shared machine the fairer figure)."""
    from quadmj.campaign import evaluate as ev
    from quadmj.campaign.spec import CampaignSpec, parse_axis

    loop, n, timestep = physics_loop()
    spec = CampaignSpec(task="2", controllers=("lqr",), axes=(parse_axis("noise_seed=0:1000"),),
                        samples=runs)  # fmt: skip
    prepared = ev.prepare_all(spec)["lqr"]
    items = ev.run_items(spec)
    ev.run_one(prepared, items[0])  # warm
    phys, phys_cpu, per_run, per_run_cpu, loop_wall, ratios, cpu_ratios = ([] for _ in range(7))
    for _ in range(repeats):
        c0 = time.process_time()
        phys.append(loop())
        phys_cpu.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        rows = [ev.run_one(prepared, it) for it in items]
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        simulated = sum(r["steps"] for r in rows) * prepared.task.dt
        per_run.append(wall / len(items))
        per_run_cpu.append(cpu / len(items))
        loop_wall.append(statistics.median(r["sim_wall_s"] for r in rows))
        ratios.append((simulated / wall) / (30.0 / phys[-1]))
        cpu_ratios.append((simulated / cpu) / (30.0 / phys_cpu[-1]))
    return {
        "physics_us_per_step": statistics.median(phys) / n * 1e6,
        "physics_real_time_factor": 30.0 / statistics.median(phys),
        "physics_cpu_real_time_factor": 30.0 / statistics.median(phys_cpu),
        "timestep_s": timestep,
        "runs": runs,
        "wall_per_run_s": statistics.median(per_run),
        "cpu_per_run_s": statistics.median(per_run_cpu),
        "loop_wall_per_run_s": statistics.median(loop_wall),
        "real_time_factor": 30.0 / statistics.median(per_run),
        "share_of_physics_speed": statistics.median(ratios),
        "share_of_physics_speed_cpu": statistics.median(cpu_ratios),
    }


def shipped_size(spec) -> dict:
    """The pickled prepared designs that reach each worker once: size and (un)pickle time."""
    import pickle

    from quadmj.campaign import evaluate as ev

    shared = ev.prepare_all(spec)
    t0 = time.perf_counter()
    blob = pickle.dumps(shared, protocol=pickle.HIGHEST_PROTOCOL)
    t1 = time.perf_counter()
    pickle.loads(blob)
    return {"bytes": len(blob), "dumps_s": t1 - t0, "loads_s": time.perf_counter() - t1}


def _physics_job(loops: int) -> float:
    loop, _, _ = physics_loop()
    loop()  # warm
    t0 = time.perf_counter()
    for _ in range(loops):
        loop()
    return time.perf_counter() - t0


def physics_ceiling(loops: int = 8) -> dict:
    """The machine's own scaling: bare mj_step loops (no quadmj) in 1 and in 2 processes
    at once, in the order 1, 2, 2, 1: the throughput ratio is what 2 workers can reach
    on this machine now (cores shared with other jobs, or hyperthreads, cap it)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    rates: dict[int, list[float]] = {1: [], 2: []}
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        list(pool.map(_physics_job, [1, 1]))  # start both processes
        for n in (1, 2, 2, 1):
            t0 = time.perf_counter()
            list(pool.map(_physics_job, [loops] * n))
            rates[n].append(n * loops / (time.perf_counter() - t0))
    r1, r2 = statistics.mean(rates[1]), statistics.mean(rates[2])
    return {"loops_per_s_1": r1, "loops_per_s_2": r2, "speedup": r2 / r1}


def run_campaign(spec, executor) -> dict:
    from quadmj.campaign.sweep import sweep

    stamps: list[tuple[float, float]] = []  # (wall, this process's CPU) at each row
    cpu_rows: list[float] = []
    wall_rows: list[float] = []
    first: dict[str, int] = {}  # worker -> index of its first row

    def on_row(k, row):
        stamps.append((time.perf_counter(), time.process_time()))
        cpu_rows.append(row.get("cpu_s") or 0.0)
        wall_rows.append(row.get("wall_s") or 0.0)
        first.setdefault(row.get("worker") or "", len(stamps) - 1)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = sweep(spec, tmp, executor=executor, plots=False, on_row=on_row)
        total = time.perf_counter() - t0
    n = res.ran
    # steady: from the moment every worker has delivered a row (its start-up and first
    # run behind it) to the last row
    k0 = max(first.values()) if first else 0
    while k0 + 1 < n and stamps[k0 + 1][0] - stamps[k0][0] < 1e-3:
        k0 += 1  # the rest of that task's rows (a Dask task returns several at once)
    span = stamps[-1][0] - stamps[k0][0] if n - k0 > 1 else 0.0
    steady = (n - 1 - k0) / span if span > 0 else None
    verdicts = {c: {k: v for k, v in s.items() if k in ("tracked", "offset", "diverged",
                "error")} for c, s in res.summary["controllers"].items()}  # fmt: skip
    return {
        "executor": res.executor,
        "runs": n,
        "wall_s": total,
        "runs_wall_s": res.timings.get("runs"),
        "prepare_s": res.timings.get("prepare"),
        "runs_per_s": n / total,
        "steady_runs_per_s": steady,
        # between the first and the last row: the workers' CPU per second (how many cores
        # the runs kept busy), the main process's CPU per run (database, scheduling)
        "busy_workers": sum(cpu_rows[k0 + 1 :]) / span if span > 0 else None,
        "main_cpu_per_run_s": (stamps[-1][1] - stamps[k0][1]) / (n - 1 - k0) if span else None,
        "worker_cpu_per_run_s": statistics.median(cpu_rows),
        "worker_wall_per_run_s": statistics.median(wall_rows),
        "verdicts": verdicts,
        "load_avg_1min": os.getloadavg()[0],
    }


def scaling(executors, runs: int, ceiling: float | None = None) -> dict:
    """The same LQR campaign on 1 and 2 workers of each executor, in the order 1, 2, 2, 1
    (so that a drift of the machine's load counts against both): steady runs/s (once
    every worker has delivered a row: start-up and the one-off preparation excluded)
    and the speedup."""
    from quadmj.campaign.executors import DaskLocal, ProcessPool

    spec = campaign(["lqr"], runs)
    out = {}
    for name in executors:
        res: dict[int, list[dict]] = {1: [], 2: []}
        for n in (1, 2, 2, 1):
            ex = ProcessPool(n) if name == "pool" else DaskLocal(n)
            res[n].append(run_campaign(spec, ex))
        rate = {n: statistics.mean(r["steady_runs_per_s"] or 0.0 for r in res[n]) for n in res}
        total = {n: statistics.mean(r["runs_per_s"] for r in res[n]) for n in res}
        out[name] = {
            "1": res[1],
            "2": res[2],
            "steady_speedup": rate[2] / max(rate[1], 1e-9),
            "speedup": total[2] / max(total[1], 1e-9),
        }
        o = out[name]
        w = {n: statistics.mean(r["worker_cpu_per_run_s"] for r in res[n]) for n in res}
        ww = {n: statistics.mean(r["worker_wall_per_run_s"] for r in res[n]) for n in res}
        busy = statistics.mean(r["busy_workers"] or 0.0 for r in res[2])
        main_cpu = statistics.mean(r["main_cpu_per_run_s"] or 0.0 for r in res[2])
        print(
            f"scaling {name}, {spec.n_runs} LQR runs x4 (1, 2, 2, 1 workers): steady "
            f"{rate[1]:.1f} -> {rate[2]:.1f} runs/s = x{o['steady_speedup']:.2f} (floor "
            f"1.8; the machine's own x{ceiling or float('nan'):.2f}; whole campaigns with "
            f"start-up and preparation x{o['speedup']:.2f}); "
            f"per run in a worker (1 / 2 workers) CPU {w[1] * 1e3:.0f} / {w[2] * 1e3:.0f} "
            f"ms, wall {ww[1] * 1e3:.0f} / {ww[2] * 1e3:.0f} ms; with 2 workers "
            f"{busy:.2f} cores busy running and {main_cpu * 1e3:.1f} ms of the main "
            f"process per run; load {statistics.mean(r['load_avg_1min'] for r in res[2]):.1f}"
        )
    return out


def main() -> None:
    from quadmj.campaign.executors import DaskLocal, ProcessPool

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lqr", type=int, default=1000, help="LQR runs of the full campaign")
    ap.add_argument("--mpc", type=int, default=200, help="MPC runs of the full campaign")
    ap.add_argument("--scaling-runs", type=int, default=120, help="LQR runs per scaling campaign")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--single-runs", type=int, default=10, help="LQR runs per single repeat")
    ap.add_argument("--only", default="single,scaling,full")
    ap.add_argument("--executors", default="pool,dask")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args()
    parts = set(args.only.split(","))
    executors = args.executors.split(",")
    out: dict = {"cpus": os.cpu_count(), "load_avg_start": os.getloadavg()}
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()} (shared machine)")
    if "single" in parts:
        out["single"] = s = single_worker(args.repeats, args.single_runs)
        print(
            f"physics only: bare mj_step loop, {s['physics_us_per_step']:.1f} us/step at "
            f"{s['timestep_s'] * 1e3:g} ms, {s['physics_real_time_factor']:.0f}x real time"
        )
        print(
            f"one worker, LQR runs: {s['wall_per_run_s'] * 1e3:.0f} ms per 30 s run "
            f"(loop {s['loop_wall_per_run_s'] * 1e3:.0f} ms), {s['real_time_factor']:.0f}x "
            f"real time = {s['share_of_physics_speed']:.0%} of the physics-only speed "
            f"(floor 80 %; CPU time: {s['cpu_per_run_s'] * 1e3:.0f} ms per run, "
            f"{s['share_of_physics_speed_cpu']:.0%}; medians of {args.repeats} interleaved "
            f"repeats of {s['runs']} runs)"
        )
    if "scaling" in parts:
        out["shipped"] = sh = shipped_size(campaign(["lqr", "mpc"], 2))
        print(
            f"shipped once per worker: the prepared LQR and MPC designs, "
            f"{sh['bytes'] / 1e6:.1f} MB pickled ({sh['dumps_s'] * 1e3:.0f} ms to pickle, "
            f"{sh['loads_s'] * 1e3:.0f} ms to unpickle)"
        )
        out["ceiling"] = ce = physics_ceiling()
        print(
            f"the machine now: bare mj_step loops in 2 processes at once run x"
            f"{ce['speedup']:.2f} the throughput of 1 (what 2 workers can reach here)"
        )
        out["scaling"] = scaling(executors, args.scaling_runs, ce["speedup"])
    if "full" in parts:
        out["full"] = {}
        for ctrl, n in (("lqr", args.lqr), ("mpc", args.mpc)):
            if n <= 0:
                continue
            spec = campaign([ctrl], n)
            for name in executors:
                ex = ProcessPool() if name == "pool" else DaskLocal(ProcessPool().workers)
                r = run_campaign(spec, ex)
                out["full"][f"{ctrl}-{name}"] = r
                print(
                    f"{n} {ctrl.upper()} runs of task 2 on the {r['executor']}: "
                    f"{r['wall_s']:.1f} s wall, {r['runs_per_s']:.2f} runs/s "
                    f"(steady {r['steady_runs_per_s']:.2f}), verdicts {r['verdicts'][ctrl]}, "
                    f"load {r['load_avg_1min']:.1f}"
                )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":  # worker processes re-import the main module
    main()
