"""Benchmark of the estimator: one EKF step, and the LQR closed loop with output feedback.

  python benchmarks/bench_estimation.py            # about 20 s
  python benchmarks/bench_estimation.py --repeats 7

1. One ``ExtendedKalmanFilter.update`` (predict + update, the Python call included) per
   sensor set, EKF and iterated EKF: the median over ``repeats`` blocks of 5000 steps of
   the per-step time [us] (wall clock, and this process's CPU time, which a busy machine
   inflates less), on a hovering state with noisy measurements.
2. The 30 s task-2 LQR closed loop in MuJoCo (rotor limits on, the report's start):
   real-time factor (wall clock of the loop, and this process's CPU time) with the true
   state and with each sensor set + EKF: medians of ``repeats`` interleaved rounds; the
   design is computed once.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from quadmj import estimation as E
from quadmj import sensors as S
from quadmj.estimation import make_output_feedback
from quadmj.params import Params
from quadmj.runs import TrackSettings, make_controller, make_plant, prepare
from quadmj.sim import Scenario, run_closed_loop
from quadmj.tasks import get_task


def bench_step(name: str, iterations: int, repeats: int, steps: int = 5000):
    sset = S.SensorSet(name)
    ekf = E.ExtendedKalmanFilter(sset, dt=0.01, iterations=iterations)
    sens = S.Sensors(sset, seed=0)
    x = np.zeros(8)
    u = np.array([Params().hover_thrust, 0.0])
    raw = S.raw_channels(x, u)
    Y = np.array([sens.measure(raw) for _ in range(steps)])
    ekf.reset(x)
    ekf.update(Y[0], u)  # compile / warm up
    wall, cpu = [], []
    for _ in range(repeats):
        ekf.reset(x)
        t0, c0 = time.perf_counter(), time.process_time()
        for y in Y:
            ekf.update(y, u)
        wall.append((time.perf_counter() - t0) / steps * 1e6)
        cpu.append((time.process_time() - c0) / steps * 1e6)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print("| sensor set | estimator | one step, wall [us] | one step, CPU [us] |")
    print("|---|---|---|---|")
    for name in S.SENSOR_SETS:
        for est, it in (("ekf", 1), ("iekf", E.IEKF_ITERATIONS)):
            wall, cpu = bench_step(name, it, args.repeats)
            print(f"| {name} | {est} | {wall:.2f} | {cpu:.2f} |", flush=True)
    task = get_task("2")
    st = TrackSettings(controller="lqr", ics=())
    prepared = prepare(task, st)
    opt = prepared.optimization
    configs = (None, *S.SENSOR_SETS)
    wall: dict = {c: [] for c in configs}
    cpu: dict = {c: [] for c in configs}
    est: dict = {c: [] for c in configs}
    for _ in range(args.repeats):  # interleaved rounds: the machine's load hits all alike
        for sensors in configs:
            sc = Scenario(sensors=sensors)
            plant = make_plant(st, dt=task.dt, params=task.params, scenario=sc)
            ctrl = make_controller(st, prepared.design)
            fb = make_output_feedback(sc, dt=task.dt, params=task.params)
            c0 = time.process_time()
            cl = run_closed_loop(
                plant, ctrl, x0=sc.initial_state(opt.x[0]), x_opt=opt.x, u_opt=opt.u, **fb
            )
            cpu[sensors].append(cl.t[-1] / (time.process_time() - c0))
            wall[sensors].append(cl.t[-1] / cl.wall_time_s)
            if cl.x_est is not None:
                est[sensors].append(float(np.nanmedian(cl.estimator_stats["step_time_us"])))
    print()
    print(
        "| LQR closed loop, task 2, MuJoCo | real time, wall (median) | real time, CPU "
        "(median) | estimator step p50 [us] |"
    )
    print("|---|---|---|---|")
    for sensors in configs:
        label = "true state" if sensors is None else f"{sensors} + EKF"
        p50 = f"{statistics.median(est[sensors]):.2f}" if est[sensors] else "-"
        print(
            f"| {label} | {statistics.median(wall[sensors]):.0f}x | "
            f"{statistics.median(cpu[sensors]):.0f}x | {p50} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
