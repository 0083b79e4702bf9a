"""Goal of issue #11: tuned tracking weights against the defaults (and the report's weights)
on a held-out campaign over the envelope of issue #8, for the LQR and the MPC.

    python benchmarks/bench_tune.py [--controllers lqr,mpc] [--train 24] [--val 48]
        [--trials 30] [--mpc-train 48] [--mpc-trials 20] [--jobs 2] [--out runs/bench-tune]

The envelope: every plant change of #8 at once, drawn by a Latin hypercube (load mass
x0.5-1.6, link length x0.7-1.3, drone mass x0.8-1.25, drone inertia x0.5-2, rotor arm
x0.8-1.2, rotor lag 3-30 ms (below ~2 ms the lagged rotors are numerically unstable in
the twin's RK4 at 5 ms, a plant defect reported to #8), steady wind 0-3 m/s at air density
1.204, sensor noise std 0-0.003), rotor limits on, from the report's perturbed start
(alpha0 = 0.3, theta0 = 0.25), task 2 (30 s). Training draws: seed 0; held-out: seed 1.

For each controller: ``quadmj.tuning.tune`` from the defaults (TPE, median pruning), then
the starting (default) weights, the tuned ones and the report's weights
(``--set tracking.Q= --set tracking.R= --set tracking.Qi=300,300``) on the same held-out
campaign. Prints a table and writes ``OUT/bench_tune.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

ENVELOPE = (
    "load_mass=0.5:1.6",
    "link_length=0.7:1.3",
    "drone_mass=0.8:1.25",
    "drone_inertia=0.5:2",
    "rotor_arm=0.8:1.2",
    "actuator_lag=0.003:0.03",
    "wind=0:3",
    "noise=0:0.003",
)
REPORT = {"tracking.Q": "", "tracking.R": "", "tracking.Qi": "300,300"}


def main() -> None:
    from quadmj.campaign.executors import ProcessPool
    from quadmj.campaign.spec import parse_axis
    from quadmj.tuning.score import score
    from quadmj.tuning.study import TuneSpec, run_campaign, tune

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="lqr,mpc")
    ap.add_argument("--train", type=int, default=24)
    ap.add_argument("--val", type=int, default=48)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--mpc-train", type=int, default=48)
    ap.add_argument("--mpc-trials", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/bench-tune")
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    axes = tuple(parse_axis(a) for a in ENVELOPE)
    results = {}
    for ctrl in args.controllers.split(","):
        mpc = ctrl == "mpc"
        spec = TuneSpec(
            controller=ctrl,
            axes=axes,
            mismatch="air_density=1.204",
            train_samples=args.mpc_train if mpc else args.train,
            val_samples=args.val,
            seed=args.seed,
        )
        trials = args.mpc_trials if mpc else args.trials
        executor = ProcessPool(args.jobs)
        t0 = time.perf_counter()
        res = tune(spec, out / ctrl, trials=trials, executor=executor, progress=True)
        wall = time.perf_counter() - t0
        rspec = TuneSpec(**{**_fields(spec), "overrides": REPORT})
        rep = score(run_campaign(rspec.campaign(rspec.start_config(), validation=True), executor))
        s = res.summary
        results[ctrl] = {
            "defaults": s["baseline"],
            "tuned": s["tuned"],
            "report": rep.to_dict(),
            "improvement_vs_defaults": s["improvement"],
            "improvement_vs_report": (rep.score - s["tuned"]["score"]) / rep.score,
            "tuned_weights": s["tuned_weights"],
            "trials": s["trials"],
            "wall_s_total": wall,
            "wall_s": s["wall_s"],
            "train_samples": spec.train_samples,
            "val_samples": spec.val_samples,
        }
        _print(ctrl, results[ctrl])
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench_tune.json"
    earlier = json.loads(path.read_text()) if path.is_file() else {}
    path.write_text(json.dumps({**earlier, **results}, indent=2))


def _fields(spec) -> dict:
    import dataclasses

    return {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}


def _print(ctrl: str, r: dict) -> None:
    t = r["trials"]
    print(
        f"\n{ctrl}: {t['total']} trials ({t['complete']} complete, {t['pruned']} pruned), "
        f"train {r['train_samples']}, held-out {r['val_samples']}; {r['wall_s_total']:.0f} s"
    )
    print("| weights | score | tracked | RMS error p90 | effort |")
    print("|---|---|---|---|---|")
    for name in ("report", "defaults", "tuned"):
        v = r[name]
        print(
            f"| {name} | {v['score']:.3f} | {v['success_rate']:.0%} | "
            f"{v['error_p90'] * 1e3:.1f} mm | {v['effort'] * 1e3:.0f} mN |"
        )
    print(
        f"improvement vs defaults {r['improvement_vs_defaults']:+.1%}, "
        f"vs report {r['improvement_vs_report']:+.1%}"
    )
    print("tuned:", json.dumps(r["tuned_weights"]))


if __name__ == "__main__":
    main()
