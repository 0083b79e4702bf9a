"""``sweep(spec, out_dir)``: run a campaign, resumably, and write its reports.

1. open ``out_dir/campaign.sqlite`` (a different spec there: InputError naming it);
2. list every run (each scenario x each controller), skip those already in the database;
3. prepare each controller's design once and ship it to the executor's workers;
4. commit each row as it arrives (Ctrl-C or a crash loses at most the runs in flight);
5. write ``runs.csv``, ``summary.json`` and the plots (``quadmj.campaign.report``).

Running the same command again resumes; on a complete campaign it only rewrites the
reports.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from collections.abc import Callable
from typing import Any

from quadmj.campaign.spec import CampaignSpec
from quadmj.campaign.store import Store

__all__ = ["SweepResult", "show", "sweep"]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What a sweep did: ``ran`` runs now (``skipped`` were already done), the summary
    (``quadmj.campaign.report.summarize``), the files, timings [s] and the executor."""

    spec: CampaignSpec
    out_dir: pathlib.Path
    ran: int
    skipped: int
    summary: dict
    files: dict[str, pathlib.Path]
    timings: dict[str, float]
    executor: str


def sweep(
    spec: CampaignSpec,
    out_dir: str | os.PathLike,
    *,
    executor=None,
    progress: bool = False,
    plots: bool = True,
    evaluate: Callable[..., dict] | None = None,
    on_row: Callable[[int, dict], None] | None = None,
) -> SweepResult:
    """Run ``spec`` into ``out_dir`` (see the module docstring). ``executor``: one of
    ``quadmj.campaign.executors`` (default: a process pool over every core).
    ``evaluate(prepared, item) -> row`` replaces the run itself (default
    ``quadmj.campaign.evaluate.run_one``; a module-level function, for fault tests).
    ``on_row(k, row)`` is called after the k-th row of this call is committed."""
    from quadmj.campaign import evaluate as ev
    from quadmj.campaign import report
    from quadmj.campaign.executors import ProcessPool
    from quadmj.runs import progress_bar

    out = pathlib.Path(out_dir)
    timings: dict[str, float] = {}
    executor = executor or ProcessPool()
    evaluate = evaluate or ev.run_one
    with Store.open(out, spec) as store:
        items = ev.run_items(spec)
        done = store.done_ids()
        todo = [it for it in items if it.run_id not in done]
        ran = 0
        if todo:
            t0 = time.perf_counter()
            shared = ev.prepare_all(spec)
            timings["prepare"] = time.perf_counter() - t0
            bar = progress_bar(progress, desc="sweep", total=len(items), unit="run")
            bar.update(len(items) - len(todo))
            counts: dict[str, int] = {}
            t0 = time.perf_counter()
            try:
                for item, row in executor.run(evaluate, shared, todo):
                    row = _complete_row(item, row)
                    if store.insert(row):
                        ran += 1
                        counts[row["verdict"]] = counts.get(row["verdict"], 0) + 1
                    bar.update(1)
                    bar.set_postfix_str(" ".join(f"{k} {v}" for k, v in sorted(counts.items())))
                    if on_row is not None:
                        on_row(ran, row)
            finally:
                bar.close()
                timings["runs"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows = store.rows()
    files = {"database": out / "campaign.sqlite"}
    files.update(report.write_reports(out, spec, rows, plots=plots))
    timings["reports"] = time.perf_counter() - t0
    summary = json.loads(files["summary"].read_text())
    return SweepResult(
        spec, out, ran, len(items) - len(todo), summary, files, timings, executor.describe()
    )


def _complete_row(item, row: dict) -> dict:
    import datetime

    out = {
        "run_id": item.run_id,
        "scenario_id": item.scenario_id,
        "controller": item.controller,
        **item.values,
        "scenario_seed": item.scenario_seed,
        "scenario": json.dumps(_scenario_dict(item.scenario)),
        **row,
    }
    if out["verdict"] == "error":
        out.setdefault("tail_error", None)
    out["finished_at"] = datetime.datetime.now(datetime.timezone.utc).isoformat(
        timespec="milliseconds"
    )
    return out


def _scenario_dict(scenario) -> dict[str, Any]:
    out = {
        "perturb": dict(scenario.perturb),
        "mismatch": dataclasses.asdict(scenario.mismatch),
        "noise_std": scenario.noise_std,
        "seed": scenario.seed,
    }
    if scenario.sensors is not None:  # output feedback
        out.update(
            sensors=scenario.sensors,
            estimator=scenario.estimator,
            sensor_noise=scenario.sensor_noise.to_dict(),
            process_noise=scenario.process_noise.to_dict(),
        )
    return out


def show(
    out_dir: str | os.PathLike,
    *,
    run_id: str | None = None,
    worst: str | None = None,
    video=None,
    plots: bool = True,
    progress: bool = False,
):
    """Re-run one scenario of a campaign with ``quadmj.runs.track`` (its files, its plots
    with ``plots`` and its video with ``video``, in ``out_dir/show/<run_id>``). ``worst``:
    the worst run of that controller (summary.json's ``worst_run_id``). Returns (row,
    TrackRun)."""
    from quadmj.campaign.evaluate import track_settings
    from quadmj.campaign.report import worst_run
    from quadmj.campaign.store import read_spec
    from quadmj.errors import InputError
    from quadmj.runs import track
    from quadmj.sim import Scenario
    from quadmj.variants import Mismatch

    out = pathlib.Path(out_dir)
    spec = CampaignSpec.from_dict(read_spec(out))
    if (run_id is None) == (worst is None):
        raise InputError("sweep show needs exactly one of --run ID or --worst CONTROLLER")
    with Store(out / "campaign.sqlite", [a.name for a in spec.axes]) as store:
        rows = store.rows()
    if worst is not None:
        if worst not in spec.controllers:
            raise InputError(
                f"controller {worst!r} is not in this campaign ({', '.join(spec.controllers)})"
            )
        row = worst_run([r for r in rows if r["controller"] == worst])
        if row is None:
            raise InputError(f"no finished run of {worst} in {out}")
    else:
        row = next((r for r in rows if r["run_id"] == run_id), None)
        if row is None:
            ids = ", ".join(r["run_id"] for r in rows[:3])
            raise InputError(f"no run {run_id!r} in {out} (ids look like {ids}, ...)")
    data = json.loads(row["scenario"])
    scenario = Scenario(
        perturb=data["perturb"],
        mismatch=Mismatch(**data["mismatch"]),
        noise_std=data["noise_std"],
        seed=data["seed"],
        sensors=data.get("sensors"),
        estimator=data.get("estimator", "ekf"),
        sensor_noise=data.get("sensor_noise"),
        process_noise=data.get("process_noise"),
    )
    settings = track_settings(spec, row["controller"], scenario)
    target = out / "show" / row["run_id"]
    run = track(
        spec.task_object(),
        settings,
        target,
        video=video,
        video_path=target / f"{row['run_id']}.mp4" if video is not None else None,
        plots=plots,
        progress=progress,
    )
    return row, run
