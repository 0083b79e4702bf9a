"""Benchmark of the estimator: one EKF step, and the LQR closed loop with output feedback.

  python benchmarks/bench_estimation.py            # about 20 s
  python benchmarks/bench_estimation.py --repeats 7

1. One ``ExtendedKalmanFilter.update`` (predict + update, the Python call included) per
   sensor set, EKF and iterated EKF: the median over ``repeats`` blocks of 5000 steps of
   the per-step time [us] (wall clock, and this process's CPU time, which a busy machine
   inflates less), on a hovering state with noisy measurements.
2. The 30 s task-2 LQR closed loop in MuJoCo (rotor limits on, the report's start):
   real-time factor with the true state and with each sensor set + EKF (median of
   ``repeats`` runs; the design is computed once).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from quadmj import estimation as E
from quadmj import sensors as S
from quadmj.params import Params
from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.sim import Scenario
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
    prepared = prepare(task, TrackSettings(controller="lqr", ics=()))
    print()
    print("| LQR closed loop, task 2, MuJoCo | real time (median) | estimator step p50 [us] |")
    print("|---|---|---|")
    for sensors in (None, *S.SENSOR_SETS):
        rtf, est = [], []
        for _ in range(args.repeats):
            res = simulate(prepared, Scenario(sensors=sensors))
            cl = res.closed_loop
            rtf.append(cl.t[-1] / cl.wall_time_s)
            if cl.x_est is not None:
                est.append(res.metrics["estimation"]["step_time_us"]["p50"])
        label = "true state" if sensors is None else f"{sensors} + EKF"
        p50 = f"{statistics.median(est):.2f}" if est else "-"
        print(f"| {label} | {statistics.median(rtf):.0f}x | {p50} |", flush=True)


if __name__ == "__main__":
    main()
