"""Output feedback across the mismatch envelope of issue #8: verdict table per sensor set.

  python benchmarks/envelope_estimation.py                       # LQR and MPC, both sets
  python benchmarks/envelope_estimation.py --controllers lqr --sensors pose+encoder
  python benchmarks/envelope_estimation.py --sensors truth    # the true state (no noise)

Task 2 in MuJoCo from the report's start (alpha0 = 0.3, theta0 = 0.25), default sensor
noise, the EKF (``--estimator``), rotor limits on, the default designs
(``quadmj.runs.prepare``); one plant change at a time at the ends of the envelope
("sensor noise x3": every sensor's noise and bias x3; with ``--sensors truth`` the true
state plus 3 mm / 3 mrad noise on every state, #8's corner). For each run: the verdict
(``quadmj.verdict.judge``), the max position error over the last 5 s, the max error, the
estimation RMS of alpha after 5 s, the mean NEES and the real-time factor. Prints a
Markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.sim import Scenario
from quadmj.tasks import get_task
from quadmj.variants import AIR_DENSITY, Mismatch

CORNERS = [
    ("nominal", {}),
    ("load_mass x0.5", {"load_mass": 0.5}),
    ("load_mass x1.6", {"load_mass": 1.6}),
    ("link_length x0.7", {"link_length": 0.7}),
    ("link_length x1.3", {"link_length": 1.3}),
    ("drone_mass x0.8", {"drone_mass": 0.8}),
    ("drone_mass x1.25", {"drone_mass": 1.25}),
    ("drone_inertia x0.5", {"drone_inertia": 0.5}),
    ("drone_inertia x2", {"drone_inertia": 2.0}),
    ("rotor_arm x0.8", {"rotor_arm": 0.8}),
    ("rotor_arm x1.2", {"rotor_arm": 1.2}),
    ("rotor lag 10 ms", {"actuator_lag": 0.01}),
    ("rotor lag 20 ms", {"actuator_lag": 0.02}),
    ("rotor lag 30 ms", {"actuator_lag": 0.03}),
    ("wind 1 m/s", {"air_density": AIR_DENSITY, "wind": 1.0}),
    ("wind 3 m/s", {"air_density": AIR_DENSITY, "wind": 3.0}),
    ("sensor noise x3", "noise"),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controllers", default="lqr,mpc")
    ap.add_argument("--sensors", default="pose+encoder,pose+imu")
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--corners", default="", help="comma-separated corner labels (default all)")
    ap.add_argument("--process-noise", default=None)
    ap.add_argument("--sensor-noise", default=None)
    args = ap.parse_args()
    task = get_task("2")
    wanted = [c for c in args.corners.split(",") if c]
    print(
        "| sensors | controller | plant change | verdict | error last 5 s [mm] | max error [mm] "
        "| alpha est. RMS after 5 s [mrad] | NEES mean | real time |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for ctrl_name in args.controllers.split(","):
        prepared = prepare(task, TrackSettings(controller=ctrl_name, ics=()))
        for sensors in args.sensors.split(","):
            for label, change in CORNERS:
                if wanted and label not in wanted:
                    continue
                noise = args.sensor_noise
                mm = Mismatch()
                if change == "noise":
                    noise = "scale=3" if noise is None else noise + ",scale=3"
                else:
                    mm = Mismatch(**change)
                sc = Scenario(
                    mismatch=mm,
                    sensors=None if sensors == "truth" else sensors,
                    estimator=args.estimator,
                    sensor_noise=noise,
                    process_noise=args.process_noise,
                    noise_std=0.003 if (sensors == "truth" and change == "noise") else 0.0,
                )
                t0 = time.perf_counter()
                res = simulate(prepared, sc)
                wall = time.perf_counter() - t0
                cl = res.closed_loop
                late = cl.t >= cl.t[-1] - 5.0
                pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
                est = res.metrics.get("estimation")
                alpha = est["rms_after"]["alpha"] if est else None
                nees = est["nees"]["mean"] if est and "nees" in est else None
                print(
                    f"| {sensors} | {ctrl_name} | {label} | {res.verdict.verdict} | "
                    f"{pos[late].max() * 1e3:.2f} | {pos.max() * 1e3:.1f} | "
                    f"{'-' if alpha is None else f'{alpha * 1e3:.2f}'} | "
                    f"{'-' if nees is None else f'{nees:.3g}'} | "
                    f"{cl.t[-1] / cl.wall_time_s:.0f}x |",
                    flush=True,
                )
                del wall


if __name__ == "__main__":
    main()
