"""Benchmark of tracking: MPC solve times and accuracy, closed-loop speed, mismatch sweep.

  python benchmarks/bench_tracking.py           # everything (about two minutes)
  python benchmarks/bench_tracking.py --quick   # no mismatch sweep

Tables:
1. MPC per step, T_pred = 20: (a) the peers' setting: regulating at hover (LTI) with the
   input bounds only, from alpha0 = 0.3, theta0 = 0.25, 500 steps on the model; (b) task 2
   in MuJoCo, 3000 steps, the report's input and (soft) state bounds. For each: OSQP solve
   time p50/p99/max, iterations with the shifted warm start, OSQP's own warm start and a
   cold start, and the largest distance of the applied input to a tightly solved QP
   (eps 1e-10, polished) at every 10th step.
2. Closed-loop wall time in MuJoCo for the whole 30 s task 2: LQR and MPC.
3. Mismatch sweep (task 2, MuJoCo, the report's start): LQR with integral action (the
   default), plain TV-LQR (the report's), MPC.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from quadmj.equilibria import hover
from quadmj.metrics import percentiles, tracking_metrics
from quadmj.mpc import MPCController, MPCSettings, OSQPSettings
from quadmj.runs import solve_task
from quadmj.sim import ModelPlant, MujocoPlant, Scenario, run_closed_loop
from quadmj.tasks import get_task
from quadmj.tracking import LQRController, TrackingWeights, design_tracking
from quadmj.variants import AIR_DENSITY, Mismatch

TIGHT = OSQPSettings(
    eps_abs=1e-10, eps_rel=1e-10, max_iter=400_000, polishing=True, polish_refine_iter=20
)
INPUT_ONLY = dict(x_min=(-np.inf,) * 8, x_max=(np.inf,) * 8)


class _Audited(MPCController):
    """An MPC that also solves every 10th QP tightly and records the input distance."""

    def __init__(self, design, settings, tight_settings):
        super().__init__(design, settings)
        self._tight = MPCController(design, tight_settings)
        self.input_error = []

    def __call__(self, t, x):
        e0 = self.design.error(t, x, self.z)
        u = super().__call__(t, x)
        if t % 10 == 0:
            k = min(t, self.problem.last)
            ref, _ = self._tight.solve_qp(t, e0)
            u_ref, _ = self.saturate(self.design.u_ref[k] + ref.du[0])
            self.input_error.append(float(np.max(np.abs(u - u_ref))))
        return u


def mpc_table(label, design, plant, x0, x_opt, u_opt, steps, bounds):
    rows = []
    variants = {
        "shifted warm start": dict(shift_warm_start=True),
        "OSQP warm start": dict(shift_warm_start=False),
        "cold start": dict(shift_warm_start=False, osqp=OSQPSettings(warm_starting=False)),
    }
    bounds = dict(bounds, qp="osqp", budget_ms=np.inf)  # this table is about OSQP itself
    for name, kw in variants.items():
        settings = MPCSettings(**bounds, **kw)
        tight = MPCSettings(**bounds, osqp=TIGHT)
        ctrl = (
            _Audited(design, settings, tight)
            if name == "shifted warm start"
            else MPCController(design, settings)
        )
        cl = run_closed_loop(plant, ctrl, x0=x0, x_opt=x_opt, u_opt=u_opt, steps=steps)
        st = cl.controller_stats
        s = percentiles(st["solve_time_ms"])
        it = percentiles(st["iterations"])
        err = max(ctrl.input_error) if isinstance(ctrl, _Audited) else None
        rows.append((name, s, it, len(st["failures"]), err, cl.wall_time_s))
    print(f"\n### {label}\n")
    print(
        "| warm start | solve p50 [ms] | p99 [ms] | max [ms] | iterations p50 / p99 / max "
        "| failed QPs | max input error vs tight QP [N] | loop wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, s, it, fails, err, wall in rows:
        err_txt = f"{err:.1e}" if err is not None else ""
        print(
            f"| {name} | {s['p50']:.3f} | {s['p99']:.3f} | {s['max']:.2f} | "
            f"{it['p50']:.0f} / {it['p99']:.0f} / {it['max']:.0f} | {fails} | {err_txt} | "
            f"{wall:.2f} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    task = get_task("2")
    _, res = solve_task(task)
    weights = TrackingWeights.from_task(task)
    x0_report = Scenario().initial_state(res.x[0])

    print("## 1. MPC per step (T_pred = 20)")
    xh, uh = hover()
    X, U = np.tile(xh, (521, 1)), np.tile(uh, (520, 1))
    lti = design_tracking(X, U, weights=weights, dt=0.01, integral=False, pad=20)
    mpc_table(
        "(a) regulation at hover, input bounds only, 500 steps on the model",
        lti,
        ModelPlant(dt=0.01),
        Scenario().initial_state(xh),
        X,
        U,
        500,
        INPUT_ONLY,
    )
    design = design_tracking(res.x, res.u, weights=weights, dt=task.dt, pad=20)
    mpc_table(
        "(b) task 2 in MuJoCo, 3000 steps, input and soft state bounds",
        design,
        MujocoPlant(dt=task.dt),
        x0_report,
        res.x,
        res.u,
        None,
        {},
    )

    print("\n## 2. Closed loop in MuJoCo, task 2 (30 s, 2999 control steps)\n")
    print("| controller | wall time [s] (median of 5) | real-time factor |")
    print("|---|---|---|")
    for name, make in (
        ("LQR (integral)", lambda: LQRController(design)),
        ("MPC", lambda: MPCController(design)),
    ):
        walls = []
        for _ in range(5):
            cl = run_closed_loop(
                MujocoPlant(dt=task.dt), make(), x0=x0_report, x_opt=res.x, u_opt=res.u
            )
            walls.append(cl.wall_time_s)
        w = statistics.median(walls)
        print(f"| {name} | {w:.3f} | {30.0 / w:.0f}x |")

    if args.quick:
        return
    print("\n## 3. Mismatch sweep (task 2, MuJoCo, alpha0 = 0.3, theta0 = 0.25)\n")
    plain = design_tracking(res.x, res.u, weights=weights, dt=task.dt, integral=False, pad=20)
    scenarios = {
        "nominal": Mismatch(),
        "load mass x1.3": Mismatch(load_mass=1.3),
        "link length x1.2": Mismatch(link_length=1.2),
        "drone inertia x1.5": Mismatch(drone_inertia=1.5),
        "drone mass x0.8": Mismatch(drone_mass=0.8),
        "air drag (still air)": Mismatch(air_density=AIR_DENSITY),
        "wind 2 m/s": Mismatch(air_density=AIR_DENSITY, wind=2.0),
        "gusts 2 m/s": Mismatch(air_density=AIR_DENSITY, gust=2.0, gust_period=3.0),
        "rotor lag 20 ms": Mismatch(actuator_lag=0.02),
    }
    print(
        "| plant | controller | max pos. error after 5 s [mm] | final [mm] | rms [mm] "
        "| settling < 5 mm [s] |"
    )
    print("|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for label, mm in scenarios.items():
        for cname, make in (
            ("LQR+I", lambda: LQRController(design)),
            ("plain LQR", lambda: LQRController(plain)),
            ("MPC", lambda: MPCController(design)),
        ):
            cl = run_closed_loop(
                MujocoPlant(dt=task.dt, mismatch=mm), make(), x0=x0_report, x_opt=res.x, u_opt=res.u
            )
            m = tracking_metrics(cl)
            late = m["max_error_after_s"]["value"]
            settle = m["settling_time_s"]
            print(
                f"| {label} | {cname} | {late * 1e3:.2f} | {m['final_error'] * 1e3:.2f} | "
                f"{m['rms_error'] * 1e3:.1f} | {'never' if settle is None else f'{settle:.2f}'}"
                f"{'' if cl.status == 'ok' else ' (' + cl.status + ')'} |"
            )
    # sensor noise on the nominal plant
    for cname, make in (
        ("LQR+I", lambda: LQRController(design)),
        ("MPC", lambda: MPCController(design)),
    ):
        cl = run_closed_loop(
            MujocoPlant(dt=task.dt),
            make(),
            x0=x0_report,
            x_opt=res.x,
            u_opt=res.u,
            noise_std=1e-3,
            seed=0,
        )
        m = tracking_metrics(cl)
        print(
            f"| noise std 1e-3 (seed 0) | {cname} | {m['max_error_after_s']['value'] * 1e3:.2f}"
            f" | {m['final_error'] * 1e3:.2f} | {m['rms_error'] * 1e3:.1f} | "
            f"{m['settling_time_s']} |"
        )
    print(f"\n(sweep wall time {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
