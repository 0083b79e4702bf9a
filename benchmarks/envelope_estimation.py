"""Output feedback across the mismatch envelope of issue #8: verdict table per sensor set.

  python benchmarks/envelope_estimation.py                       # LQR and MPC, both sets
  python benchmarks/envelope_estimation.py --controllers lqr --sensors pose+encoder
  python benchmarks/envelope_estimation.py --sensors truth    # the true state (no noise)

Task 2 in MuJoCo from the report's start (alpha0 = 0.3, theta0 = 0.25), default sensor
noise, the EKF; one plant change at a time at the ends of the envelope. For each run: the
verdict (``quadmj.verdict.judge`` when present, else the same rule: tracked = position
error <= 5 mm over the last 5 s, diverged = the run stopped, otherwise offset), the max
position error over the last 5 s, the max error, the estimation RMS of alpha and the
real-time factor. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from quadmj.estimation import estimation_metrics, make_output_feedback
from quadmj.mpc import MPCController, MPCSettings
from quadmj.runs import solve_task
from quadmj.sim import MujocoPlant, Scenario, run_closed_loop
from quadmj.tasks import get_task
from quadmj.tracking import LQRController, TrackingWeights, design_tracking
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
    ("rotor lag 30 ms", {"actuator_lag": 0.03}),
    ("wind 3 m/s", {"air_density": AIR_DENSITY, "wind": 3.0}),
    ("sensor noise x3", "noise"),
]


def _verdict(cl, tol=0.005, window=5.0):
    try:
        from quadmj.verdict import judge
    except ImportError:
        judge = None
    if judge is not None:
        v = judge(cl, tol=tol, window=window)
        return v.verdict
    if cl.status != "ok":
        return "diverged"
    late = cl.t >= cl.t[-1] - window
    pos = np.hypot(cl.error[late, 0], cl.error[late, 1])
    return "tracked" if pos.max() <= tol else "offset"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controllers", default="lqr,mpc")
    ap.add_argument("--sensors", default="pose+encoder,pose+imu")
    ap.add_argument("--corners", default="", help="comma-separated corner labels (default all)")
    ap.add_argument("--process-noise", default=None)
    ap.add_argument("--sensor-noise", default=None)
    ap.add_argument("--estimator", default="ekf")
    args = ap.parse_args()
    task = get_task("2")
    _, opt = solve_task(task)
    mpc_settings = MPCSettings()
    design = design_tracking(
        opt.x,
        opt.u,
        weights=TrackingWeights.from_task(task),
        dt=task.dt,
        params=task.params,
        pad=mpc_settings.horizon,
    )
    wanted = [c for c in args.corners.split(",") if c]
    print(
        "| sensors | controller | plant change | verdict | error last 5 s [mm] | max error [mm] "
        "| alpha est. RMS [mrad] | NEES mean | real time |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for sensors in args.sensors.split(","):
        for ctrl_name in args.controllers.split(","):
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
                    sensor_noise=noise,
                    process_noise=args.process_noise,
                    estimator=args.estimator,
                )
                plant = MujocoPlant(dt=task.dt, mismatch=mm)
                ctrl = (
                    MPCController(design, mpc_settings)
                    if ctrl_name == "mpc"
                    else LQRController(design)
                )
                t0 = time.perf_counter()
                cl = run_closed_loop(
                    plant,
                    ctrl,
                    x0=sc.initial_state(opt.x[0]),
                    x_opt=opt.x,
                    u_opt=opt.u,
                    seed=sc.seed,
                    **make_output_feedback(sc, dt=task.dt, params=task.params),
                )
                wall = time.perf_counter() - t0
                late = cl.t >= cl.t[-1] - 5.0
                pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
                em = (
                    estimation_metrics(cl)
                    if cl.x_est is not None
                    else {"rms": {"alpha": np.nan}, "nees": {"mean": np.nan}}
                )
                print(
                    f"| {sensors} | {ctrl_name} | {label} | {_verdict(cl)} | "
                    f"{pos[late].max() * 1e3:.2f} | {pos.max() * 1e3:.1f} | "
                    f"{em['rms']['alpha'] * 1e3:.2f} | {em['nees']['mean']:.3g} | "
                    f"{cl.t[-1] / wall:.0f}x |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
