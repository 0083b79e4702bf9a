"""Tuned weights against the defaults on a second held-out campaign, drawn with a seed
neither the study nor its validation used (issue #11's envelope, ``bench_tune.ENVELOPE``).

    python benchmarks/revalidate_tuned.py CONTROLLER TUNED.toml [--samples 96] [--seed 2]

Prints the robust score, success rate, RMS error p90 and effort of both weight sets.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from bench_tune import ENVELOPE


def main() -> None:
    from quadmj.campaign.executors import ProcessPool
    from quadmj.campaign.spec import parse_axis
    from quadmj.files import load_toml
    from quadmj.tuning.score import score
    from quadmj.tuning.study import TuneSpec, run_campaign

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("controller", choices=("lqr", "mpc"))
    ap.add_argument("tuned", help="a tuned.toml written by quadmj tune")
    ap.add_argument("--samples", type=int, default=96)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    spec = TuneSpec(
        controller=args.controller,
        axes=tuple(parse_axis(a) for a in ENVELOPE),
        mismatch="air_density=1.204",
        train_samples=1,
        val_samples=args.samples,
        seed=args.seed + 1,
        val_seed=args.seed,
    )
    table = load_toml(args.tuned)["tracking"]
    start = spec.start_config()
    tuned = dataclasses.replace(
        start, **{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    )
    executor = ProcessPool(args.jobs)
    results = {}
    for name, config in (("defaults", start), ("tuned", tuned)):
        s = score(run_campaign(spec.campaign(config, validation=True), executor)).to_dict()
        results[name] = {k: s[k] for k in ("score", "success_rate", "error_p90", "effort")}
        print(name, json.dumps(results[name]))
    gain = 1 - results["tuned"]["score"] / results["defaults"]["score"]
    print(f"{args.samples} held-out scenarios (seed {args.seed}): tuned score {gain:+.1%} better")


if __name__ == "__main__":
    main()
