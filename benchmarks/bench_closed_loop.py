"""Closed-loop speed against the twin's physics-only speed, interleaved in one run.

    python benchmarks/bench_closed_loop.py [--repeat 7] [--mpc]

Each round times (a) a bare ``mj_step`` loop of the shipped twin over task 2's 3000
control periods (2 RK4 steps of 5 ms each, no controller: the ceiling), (b) the LQR
closed loop of task 2 in MuJoCo as ``quadmj.runs.simulate`` runs it (the fused compiled
period, ``run_closed_loop(fast=True)``), (c) the same loop through the general loop
(``fast=False``: the previous code path, the same closed loop bit for bit), (d) a whole
``simulate`` (plant, loop, metrics, verdict), optionally (e) the MPC closed loop; and the
plant's construction: compiling the variant with a new MjData and TwinMap (the previous
code) against ``MujocoPlant(reuse=)`` of the last run's plant. Prints medians (and
min-max) of the rounds, the real-time factors and the share of the physics-only speed.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from quadmj.runs import TrackSettings, make_controller, make_plant, prepare, simulate
from quadmj.sim import MujocoPlant, run_closed_loop
from quadmj.tasks import get_task
from quadmj.twin import TwinMap
from quadmj.variants import Mismatch, make_variant


def physics_only(steps: int) -> float:
    plant = MujocoPlant(dt=0.01)
    plant.reset(plant.map.x0)
    m, d = plant.model, plant.data
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d, nstep=plant.substeps)
    return time.perf_counter() - t0


def lqr_loop(prepared, *, fast: bool) -> float:
    st, opt, task = prepared.settings, prepared.optimization, prepared.task
    plant = make_plant(st, dt=task.dt, params=task.params)
    ctrl = make_controller(st, prepared.design)
    x0 = st.scenario.initial_state(opt.x[0])
    cl = run_closed_loop(
        plant, ctrl, x0=x0, x_opt=opt.x, u_opt=opt.u, steps=prepared.steps, fast=fast
    )
    return cl.wall_time_s


def plant_builds(task, spare, mismatch):
    """Times [s] of compiling a variant with a new MjData and TwinMap and of
    MujocoPlant(reuse=spare) for the same variant, and that new plant."""
    t0 = time.perf_counter()
    model = make_variant(mismatch, params=task.params, reuse=False)
    TwinMap(model, data=mujoco.MjData(model))
    t1 = time.perf_counter()
    plant = MujocoPlant(dt=task.dt, mismatch=mismatch, params=task.params, reuse=spare)
    return t1 - t0, time.perf_counter() - t1, plant


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--mpc", action="store_true", help="also the MPC closed loop")
    args = ap.parse_args(argv)
    task = get_task("2")
    lqr = prepare(task, TrackSettings(ics=()))
    mpc = prepare(task, TrackSettings(controller="mpc", ics=())) if args.mpc else None
    steps = lqr.steps
    simulate(lqr)  # warm-up: compiled kernels
    lqr_loop(lqr, fast=False)
    names = ["physics only", "LQR closed loop", "LQR general loop", "LQR simulate()"]
    times: dict[str, list[float]] = {n: [] for n in names}
    if mpc is not None:
        simulate(mpc)
        times["MPC closed loop"] = []
    builds: dict[str, list[float]] = {"compiled": [], "reused": []}
    spare = MujocoPlant(dt=task.dt, mismatch=Mismatch(load_mass=1.1), params=task.params)
    for k in range(args.repeat):
        times["physics only"].append(physics_only(steps))
        times["LQR closed loop"].append(lqr_loop(lqr, fast=True))
        times["LQR general loop"].append(lqr_loop(lqr, fast=False))
        t0 = time.perf_counter()
        simulate(lqr)
        times["LQR simulate()"].append(time.perf_counter() - t0)
        if mpc is not None:
            times["MPC closed loop"].append(simulate(mpc).closed_loop.wall_time_s)
        a, b, spare = plant_builds(task, spare, Mismatch(load_mass=1.0 + 0.05 * (k + 1)))
        builds["compiled"].append(a)
        builds["reused"].append(b)
    horizon = steps * task.dt
    base = statistics.median(times["physics only"])
    print(f"task 2, {horizon:g} s simulated, {steps} control periods; {args.repeat} rounds")
    print(f"{'':18s} {'median':>9s} {'min-max':>17s} {'x real time':>12s} {'vs physics':>11s}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(
            f"{name:18s} {med:8.3f}s {min(ts):7.3f}-{max(ts):.3f}s {horizon / med:11.0f}x "
            f"{100 * base / med:10.0f}%"
        )
    c, r = (statistics.median(builds[k]) * 1e3 for k in ("compiled", "reused"))
    print(
        f"plant of a load_mass variant: compiled with a new MjData and TwinMap {c:.1f} ms, "
        f"reusing the last run's plant {r:.2f} ms (medians)"
    )


if __name__ == "__main__":
    main()
