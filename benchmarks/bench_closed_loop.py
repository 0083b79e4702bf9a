"""Closed-loop speed against the twin's physics-only speed, interleaved in one run.

    python benchmarks/bench_closed_loop.py [--repeat 7] [--mpc]

Each round times (a) a bare ``mj_step`` loop of the shipped twin over task 2's 3000
control periods (2 RK4 steps of 5 ms each, no controller: the ceiling) and (b) the LQR
closed loop of task 2 in MuJoCo (``quadmj.runs.simulate``: the report's start, rotor
limits, the loop's own bookkeeping), optionally (c) the MPC closed loop. Prints medians
(and min-max) of the rounds, the real-time factors and the loop's speed as a share of the
physics-only speed.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.sim import MujocoPlant
from quadmj.tasks import get_task


def physics_only(steps: int) -> float:
    plant = MujocoPlant(dt=0.01)
    plant.reset(plant.map.x0)
    m, d = plant.model, plant.data
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d, nstep=plant.substeps)
    return time.perf_counter() - t0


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
    times: dict[str, list[float]] = {"physics only": [], "LQR closed loop": []}
    if mpc is not None:
        simulate(mpc)
        times["MPC closed loop"] = []
    for _ in range(args.repeat):
        times["physics only"].append(physics_only(steps))
        times["LQR closed loop"].append(simulate(lqr).closed_loop.wall_time_s)
        if mpc is not None:
            times["MPC closed loop"].append(simulate(mpc).closed_loop.wall_time_s)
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


if __name__ == "__main__":
    main()
