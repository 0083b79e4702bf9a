"""Campaign throughput: physics-only speed, per-worker LQR throughput, scaling from 1 to
2 workers, and full campaigns on the process pool and on a Dask LocalCluster.

    python benchmarks/bench_campaign.py                       # everything (~10 min)
    python benchmarks/bench_campaign.py --lqr 200 --mpc 40    # smaller campaigns
    python benchmarks/bench_campaign.py --only single,scaling

Every campaign is task 2 (30 s runs, the whole optimal trajectory) with the load mass
drawn in 0.5-1.6 and the rotor lag in 0-30 ms (Latin hypercube), rotor limits on.
Figures are medians of ``--repeats`` (physics, single) or one campaign each (the
campaigns are long); the machine's load average is printed beside them, since the
machine may be shared. Campaign wall times include starting the executor and shipping
the prepared designs; "steady" rates are measured between the first and the last row.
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
        axes=(parse_axis("load_mass=0.5:1.6"), parse_axis("actuator_lag=0:0.03")),
        samples=samples,
        seed=0,
    )


def single_worker(repeats: int, runs: int) -> dict:
    """Physics only and LQR runs (run_one: plant, loop, verdict) in this process,
    interleaved: each repeat times the bare mj_step loop, then ``runs`` LQR runs of task 2
    (nominal plant from the report's start: every run lasts the full 30 s)."""
    from quadmj.campaign import evaluate as ev
    from quadmj.campaign.spec import CampaignSpec, parse_axis

    loop, n, timestep = physics_loop()
    spec = CampaignSpec(task="2", controllers=("lqr",), axes=(parse_axis("noise_seed=0:1000"),),
                        samples=runs)  # fmt: skip
    prepared = ev.prepare_all(spec)["lqr"]
    items = ev.run_items(spec)
    ev.run_one(prepared, items[0])  # warm
    phys, per_run, loop_wall, ratios = [], [], [], []
    for _ in range(repeats):
        phys.append(loop())
        t0 = time.perf_counter()
        rows = [ev.run_one(prepared, it) for it in items]
        wall = time.perf_counter() - t0
        simulated = sum(r["steps"] for r in rows) * prepared.task.dt
        per_run.append(wall / len(items))
        loop_wall.append(statistics.median(r["sim_wall_s"] for r in rows))
        ratios.append((simulated / wall) / (30.0 / phys[-1]))
    return {
        "physics_us_per_step": statistics.median(phys) / n * 1e6,
        "physics_real_time_factor": 30.0 / statistics.median(phys),
        "timestep_s": timestep,
        "runs": runs,
        "wall_per_run_s": statistics.median(per_run),
        "loop_wall_per_run_s": statistics.median(loop_wall),
        "real_time_factor": 30.0 / statistics.median(per_run),
        "share_of_physics_speed": statistics.median(ratios),
    }


def run_campaign(spec, executor) -> dict:
    from quadmj.campaign.sweep import sweep

    stamps: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = sweep(
            spec, tmp, executor=executor, plots=False,
            on_row=lambda k, row: stamps.append(time.perf_counter()),
        )  # fmt: skip
        total = time.perf_counter() - t0
    n = res.ran
    steady = (n - 1) / (stamps[-1] - stamps[0]) if n > 1 and stamps[-1] > stamps[0] else None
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
        "verdicts": verdicts,
        "load_avg_1min": os.getloadavg()[0],
    }


def main() -> None:
    from quadmj.campaign.executors import DaskLocal, ProcessPool

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lqr", type=int, default=1000, help="LQR runs of the full campaign")
    ap.add_argument("--mpc", type=int, default=200, help="MPC runs of the full campaign")
    ap.add_argument("--scaling-runs", type=int, default=60, help="LQR runs per scaling test")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default="single,scaling,full")
    ap.add_argument("--executors", default="pool,dask")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args()
    parts = set(args.only.split(","))
    executors = args.executors.split(",")
    out: dict = {"cpus": os.cpu_count(), "load_avg_start": os.getloadavg()}
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()} (shared machine)")
    if "single" in parts:
        out["single"] = s = single_worker(args.repeats, 10)
        print(
            f"physics only: bare mj_step loop, {s['physics_us_per_step']:.1f} us/step at "
            f"{s['timestep_s'] * 1e3:g} ms, {s['physics_real_time_factor']:.0f}x real time"
        )
        print(
            f"one worker, LQR runs: {s['wall_per_run_s'] * 1e3:.0f} ms per 30 s run "
            f"(loop {s['loop_wall_per_run_s'] * 1e3:.0f} ms), {s['real_time_factor']:.0f}x "
            f"real time = {s['share_of_physics_speed']:.0%} of the physics-only speed "
            f"(medians of {args.repeats} interleaved repeats)"
        )
    if "scaling" in parts:
        out["scaling"] = {}
        spec = campaign(["lqr"], args.scaling_runs)
        for name in executors:
            res = {}
            for n in (1, 2):
                ex = ProcessPool(n) if name == "pool" else DaskLocal(n)
                res[n] = run_campaign(spec, ex)
            sp = res[2]["runs_per_s"] / res[1]["runs_per_s"]
            st = (res[2]["steady_runs_per_s"] or 0) / max(res[1]["steady_runs_per_s"] or 1e-9, 1e-9)
            out["scaling"][name] = {"1": res[1], "2": res[2], "speedup": sp, "steady_speedup": st}
            print(
                f"scaling {name}, {spec.n_runs} LQR runs: 1 worker {res[1]['runs_per_s']:.2f} "
                f"runs/s, 2 workers {res[2]['runs_per_s']:.2f} runs/s: x{sp:.2f} "
                f"(steady x{st:.2f}; load {res[2]['load_avg_1min']:.1f})"
            )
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
