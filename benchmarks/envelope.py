"""The robustness envelope of issue #8: both controllers on task 2 from the report's
perturbed start, one plant change at a time (the corners of the stated ranges), rotor
limits on, default settings; and, on the nominal plant, initial offsets at the corners of
|alpha| <= 1 rad, |theta| <= 0.4 rad, |vx|, |vy| <= 1.5 m/s; gusts up to 3 m/s.

    python benchmarks/envelope.py [--controllers lqr,mpc] [--markdown] [--json FILE]

Prints, per corner and controller: verdict, position error after 5 s, max error, the
share of steps with a saturated rotor.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time

import numpy as np

from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.sim import Scenario
from quadmj.tasks import get_task
from quadmj.variants import AIR_DENSITY, Mismatch

START = {"alpha": 0.3, "theta": 0.25}


def plant_corners() -> list[tuple[str, Scenario]]:
    """One plant change at a time, at both ends of its range."""
    out = [("nominal", Scenario())]
    for name, values in (
        ("load_mass", (0.5, 1.6)),
        ("link_length", (0.7, 1.3)),
        ("drone_mass", (0.8, 1.25)),
        ("drone_inertia", (0.5, 2.0)),
        ("rotor_arm", (0.8, 1.2)),
        ("actuator_lag", (0.01, 0.02, 0.03)),
    ):
        for v in values:
            out.append((f"{name}={v:g}", Scenario(mismatch=Mismatch(**{name: v}))))
    for w in (1.0, 3.0):
        mm = Mismatch(air_density=AIR_DENSITY, wind=w)
        out.append((f"wind={w:g}", Scenario(mismatch=mm)))
    out.append(("noise=0.003", Scenario(noise_std=0.003, seed=1)))
    return out


def offset_corners() -> list[tuple[str, Scenario]]:
    """Initial offsets from x*_0, nominal plant: each alone at both signs, and the 16
    corners of the box together."""
    ranges = {"alpha": 1.0, "theta": 0.4, "vx": 1.5, "vy": 1.5}
    out = []
    for name, v in ranges.items():
        for sign in (1, -1):
            out.append((f"{name}0={sign * v:+g}", Scenario(perturb={name: sign * v})))
    for signs in itertools.product((1, -1), repeat=4):
        perturb = {k: s * v for (k, v), s in zip(ranges.items(), signs)}
        label = ",".join(f"{k}{s * v:+g}" for (k, v), s in zip(ranges.items(), signs))
        out.append((label, Scenario(perturb=perturb)))
    return out


def gust_cases() -> list[tuple[str, Scenario]]:
    return [
        (f"gust=3,seed={s}", Scenario(mismatch=Mismatch(air_density=AIR_DENSITY, gust=3.0, seed=s)))
        for s in (0, 1, 2)
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="lqr,mpc")
    ap.add_argument("--only", choices=("plant", "offsets", "gusts"), action="append")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    task = get_task("2")
    groups = {"plant": plant_corners, "offsets": offset_corners, "gusts": gust_cases}
    cases = [c for g in (args.only or groups) for c in groups[g]()]
    rows = []
    for controller in args.controllers.split(","):
        prepared = prepare(task, TrackSettings(controller=controller, ics=()))
        for label, scenario in cases:
            t0 = time.perf_counter()
            r = simulate(prepared, scenario)
            wall = time.perf_counter() - t0
            cl, v, m = r.closed_loop, r.verdict, r.metrics
            pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
            last10 = pos[cl.t >= cl.t[-1] - 10.0]
            row = {
                "case": label,
                "controller": controller,
                "verdict": v.verdict,
                "error_5s_mm": 1e3 * (m["position_error_at"]["5s"] or float("nan")),
                "window_error_mm": 1e3 * v.window_error,
                "max_error_mm": 1e3 * v.max_error,
                "rms_last10_mm": 1e3 * float(np.sqrt(np.mean(last10**2))),
                "saturation": v.saturation_share,
                "wall_s": wall,
                "reasons": list(v.reasons),
            }
            rows.append(row)
            print(
                f"{controller:4s} {label:38s} {v.verdict:9s} e5 {row['error_5s_mm']:8.2f} "
                f"win {row['window_error_mm']:8.3f} max {row['max_error_mm']:7.1f} mm "
                f"rms10 {row['rms_last10_mm']:7.2f} sat {100 * v.saturation_share:5.1f}% "
                f"{wall:5.2f}s",
                flush=True,
            )
    if args.markdown:
        print("\n| case | LQR verdict | e(5 s) | max | sat. | MPC verdict | e(5 s) | max | sat. |")
        print("|---|---|---|---|---|---|---|---|---|")
        by = {(r["case"], r["controller"]): r for r in rows}
        for label, _ in cases:
            cells = []
            for c in ("lqr", "mpc"):
                r = by.get((label, c))
                cells += (
                    [r["verdict"], f"{r['error_5s_mm']:.2f} mm", f"{r['max_error_mm']:.0f} mm",
                     f"{100 * r['saturation']:.1f} %"]
                    if r else ["-"] * 4
                )  # fmt: skip
            print(f"| {label} | " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    bad = [r for r in rows if r["verdict"] != "tracked" and not r["case"].startswith("gust")]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
