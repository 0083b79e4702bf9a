"""Robustness campaigns (quadmj.campaign): spec validation and sampling, the database,
resume, faults, and real executors (process pool, Dask LocalCluster, a dask scheduler with
two dask workers of which one is killed). Short horizons keep it fast."""

from __future__ import annotations

import csv
import json
import os
import pathlib
import signal
import sqlite3
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from quadmj.campaign import evaluate as ev
from quadmj.campaign.executors import DaskLocal, DaskScheduler, ProcessPool
from quadmj.campaign.report import wilson
from quadmj.campaign.spec import CampaignSpec, RunOptions, parse_axis
from quadmj.campaign.store import read_spec
from quadmj.campaign.sweep import sweep
from quadmj.cli import main

FAST = RunOptions(sim_duration=0.5, tol=0.05, tol_window=0.2)


def small_spec(**kw) -> CampaignSpec:
    base = dict(
        task="2",
        controllers=("lqr", "mpc"),
        axes=(parse_axis("load_mass=0.6:1.5"), parse_axis("actuator_lag=0,0.02")),
        samples=3,
        seed=1,
        run=FAST,
    )
    base.update(kw)
    return CampaignSpec(**base)


def db_rows(out) -> list[dict]:
    conn = sqlite3.connect(pathlib.Path(out) / "campaign.sqlite")
    conn.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in conn.execute("SELECT * FROM runs")]
    finally:
        conn.close()


def raising_evaluate(prepared, item):
    """Fault injection: scenario 1 raises, every other run is the real one."""
    if item.scenario_id == 1:
        raise RuntimeError("injected fault in scenario 1")
    return ev.run_one(prepared, item)


def slow_evaluate(prepared, item):
    """The real run, made 0.3 s longer so that workers hold runs when one is killed."""
    time.sleep(0.3)
    return ev.run_one(prepared, item)


def dying_evaluate(marks, prepared, item):
    """Fault injection: scenario 1 kills its worker process every time, scenario 2 the
    first time only (a file in ``marks`` remembers it); every other run is the real one."""
    if item.scenario_id == 1:
        os._exit(13)
    mark = pathlib.Path(marks) / item.run_id
    if item.scenario_id == 2 and not mark.exists():
        mark.touch()
        os._exit(13)
    return ev.run_one(prepared, item)


def check_complete(out, spec) -> list[dict]:
    rows = db_rows(out)
    ids = [r["run_id"] for r in rows]
    assert len(rows) == spec.n_runs == spec.n_scenarios * len(spec.controllers)
    assert len(set(ids)) == len(ids)
    assert {(r["scenario_id"], r["controller"]) for r in rows} == {
        (s, c) for s in range(spec.n_scenarios) for c in spec.controllers
    }
    summary = json.loads((pathlib.Path(out) / "summary.json").read_text())
    assert summary["runs"] == len(rows)
    for c, s in summary["controllers"].items():
        mine = [r for r in rows if r["controller"] == c]
        assert s["runs"] == len(mine)
        for v in ("tracked", "offset", "diverged", "error"):
            assert s[v] == sum(r["verdict"] == v for r in mine)
        assert s["success_rate"] == pytest.approx(s["tracked"] / len(mine))
        assert s["worst_run_id"] in {r["run_id"] for r in mine}
    with open(pathlib.Path(out) / "runs.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert sorted(r["run_id"] for r in table) == sorted(ids)
    return rows


# -- spec ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--vary", "load_mas=0.5:1"], "unknown axis 'load_mas'"),
        (["--vary", "load_mass=1.6:0.5"], "LO > HI"),
        (["--vary", "load_mass=1:1"], "empty range"),
        (["--vary", "load_mass="], "needs LO:HI"),
        (["--vary", "load_mass=0:2"], "must be > 0"),
        (["--vary", "actuator_lag=-0.01:0.02"], "must be >= 0"),
        (["--vary", "alpha=a:1"], "must be a number"),
        (["--controllers", "lqr,pid"], "unknown controller 'pid'"),
        (["--vary", "wind=0:2"], "not a valid plant"),
        (["--vary", "actuator_lag=0:0.03", "--samples", "40"], "RK4 at the model's timestep"),
        (["--task", "7"], "unknown task"),
        (["--vary", "sensor_noise=0.5:2"], "give run.sensors"),
        (["--sensors", "pose+encoder", "--estimator", "none"], "needs an estimator"),
    ],
)
def test_bad_specs_exit_2_with_one_line(tmp_path, capsys, argv, words):
    out = tmp_path / "sweep"
    assert main(["sweep", *argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
    assert not out.exists()  # validated before any output


def test_bad_toml_spec(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text('task = "2"\n[vary]\nload_mass = "0.5:1.6"\nbogus = [1, 2]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "unknown axis 'bogus'" in capsys.readouterr().err


def test_toml_spec_runs_like_the_flags(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text(
        'task = "2"\ncontrollers = "lqr"\nsamples = 2\nseed = 4\n'
        f'out = "{tmp_path / "toml"}"\n'
        "[vary]\nload_mass = { lo = 0.8, hi = 1.2 }\nactuator_lag = [0, 0.01]\n"
        "[run]\nsim_duration = 0.3\ntol = 0.05\ntol_window = 0.1\n"
    )
    assert main(["sweep", str(path), "--jobs", "1", "--no-plots", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    flags = CampaignSpec(
        controllers=("lqr",),
        axes=(parse_axis("load_mass=0.8:1.2"), parse_axis("actuator_lag=0,0.01")),
        samples=2,
        seed=4,
        run=RunOptions(sim_duration=0.3, tol=0.05, tol_window=0.1),
    )
    assert summary["digest"] == flags.digest and summary["runs"] == 4
    rows = check_complete(tmp_path / "toml", flags)
    assert not (tmp_path / "toml" / "campaign.sqlite-wal").exists()
    assert main(["sweep", str(path), "--samples", "3"]) == 2  # the file is the spec
    assert "drop --samples" in capsys.readouterr().err
    assert {r["actuator_lag"] for r in rows} == {0.0, 0.01}


def test_latin_hypercube_grid_and_common_draws():
    spec = CampaignSpec(
        controllers=("lqr", "mpc"),
        axes=(
            parse_axis("load_mass=0.5:1.6"),
            parse_axis("rotor_arm=0.8,1.2"),
            parse_axis("alpha=-1:1"),
        ),
        samples=10,
        seed=3,
    )
    points = spec.scenarios()
    assert len(points) == spec.n_scenarios == 20
    for value in (0.8, 1.2):  # each grid value carries the same 10 LHS draws
        pts = [p for p in points if p.values["rotor_arm"] == value]
        assert len(pts) == 10
        for name, lo, hi in (("load_mass", 0.5, 1.6), ("alpha", -1.0, 1.0)):
            v = np.array([p.values[name] for p in pts])
            strata = np.floor((v - lo) / (hi - lo) * 10).astype(int)
            assert sorted(strata) == list(range(10))  # one draw per stratum
    assert len({p.scenario_seed for p in points}) == 20
    items = ev.run_items(spec)
    assert len(items) == 40 and len({i.run_id for i in items}) == 40
    by_scenario: dict = {}
    for it in items:
        by_scenario.setdefault(it.scenario_id, []).append(it)
    for its in by_scenario.values():  # common random numbers: one scenario, every controller
        assert [i.controller for i in its] == ["lqr", "mpc"]
        assert its[0].scenario == its[1].scenario and its[0].values == its[1].values
    s = items[2].scenario  # a varied offset replaces the base one; the rest stays
    assert s.perturb["alpha"] == items[2].values["alpha"] and s.perturb["theta"] == 0.25
    assert s.mismatch.load_mass == items[2].values["load_mass"]
    again = CampaignSpec.from_dict(spec.to_dict())
    assert again.digest == spec.digest and again.scenarios() == points


@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (17, 40), (1, 1)])
def test_wilson_matches_scipy(k, n):
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


# -- process pool: rows, resume, faults ---------------------------------------------------


def test_pool_campaign_interrupt_and_resume(tmp_path, capsys):
    spec = small_spec()
    out = tmp_path / "c"

    def stop(k, row):
        if k == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep(spec, out, executor=ProcessPool(2), plots=False, on_row=stop)
    assert len(db_rows(out)) == 4  # committed as they finished
    res = sweep(spec, out, executor=ProcessPool(2), plots=False)
    assert (res.ran, res.skipped) == (spec.n_runs - 4, 4)
    rows = check_complete(out, spec)
    assert all(r["verdict"] in ("tracked", "offset", "diverged") for r in rows)
    # independent check of one row: the same scenario run directly, as `track` would
    prepared = ev.prepare_all(spec)
    item = ev.run_items(spec)[5]
    direct = ev.run_one(prepared[item.controller], item)
    row = next(r for r in rows if r["run_id"] == item.run_id)
    assert row["final_error"] == pytest.approx(direct["final_error"], rel=1e-9)
    assert row["verdict"] == direct["verdict"]
    # a complete campaign runs nothing again; a different spec on the same DIR: exit 2
    assert sweep(spec, out, executor=ProcessPool(1), plots=False).ran == 0
    argv = ["sweep", "--vary", "load_mass=0.6:1.5", "--vary", "actuator_lag=0,0.02"]
    argv += ["--samples", "4", "--seed", "1", "--sim-duration", "0.5", "--tol", "0.05"]
    argv += ["--tol-window", "0.2", "--out", str(out), "--quiet"]
    assert main(argv) == 2
    assert "samples 3 -> 4" in capsys.readouterr().err
    assert len(db_rows(out)) == spec.n_runs


def test_a_run_that_raises_is_recorded_and_the_rest_goes_on(tmp_path):
    spec = small_spec(controllers=("lqr",), axes=(parse_axis("load_mass=0.6:1.5"),))
    res = sweep(spec, tmp_path, executor=ProcessPool(2), plots=True, evaluate=raising_evaluate)
    assert res.files["error_cdf"].is_file() and res.files["axis_load_mass"].is_file()
    rows = check_complete(tmp_path, spec)
    bad = [r for r in rows if r["verdict"] == "error"]
    assert [r["scenario_id"] for r in bad] == [1]
    assert "injected fault in scenario 1" in bad[0]["error"]
    assert res.summary["controllers"]["lqr"]["error"] == 1
    assert all(r["final_error"] is not None for r in rows if r["verdict"] != "error")
    # show re-runs the worst run with `track`: the same numbers as its row
    show = ["sweep", "show", str(tmp_path), "--no-video", "--no-plots", "--quiet"]
    assert main([*show, "--worst", "lqr"]) == 0
    worst = res.summary["controllers"]["lqr"]["worst_run_id"]
    shown = json.loads((tmp_path / "show" / worst / "summary.json").read_text())
    row = next(r for r in rows if r["run_id"] == worst)
    assert shown["final_error"] == pytest.approx(row["final_error"], rel=1e-12)
    assert shown["verdict"] == row["verdict"]
    assert main([*show, "--run", "s9-nope"]) == 2


def test_output_feedback_campaign_with_a_sensor_noise_axis(tmp_path):
    """Sensors and an EKF in every run, their noise scaled by an axis: the scale reaches
    each scenario, the rows are the runs done directly, show re-runs the same run."""
    from quadmj.sensors import SensorNoise

    argv = ["sweep", "--controllers", "lqr", "--sensors", "pose+encoder", "--vary",
            "sensor_noise=0.5:3", "--samples", "3", "--sim-duration", "0.5", "--tol", "0.05",
            "--tol-window", "0.2", "--jobs", "2", "--no-plots", "--quiet",
            "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    spec = CampaignSpec.from_dict(read_spec(tmp_path))
    assert spec.run.sensors == "pose+encoder" and spec.to_dict()["run"]["sensors"] == "pose+encoder"
    rows = check_complete(tmp_path, spec)
    prepared = ev.prepare_all(spec)
    for item, point in zip(ev.run_items(spec), spec.scenarios()):
        scale = point.values["sensor_noise"]
        assert item.scenario.sensors == "pose+encoder"
        assert item.scenario.sensor_noise == SensorNoise().scaled(scale)
        row = next(r for r in rows if r["run_id"] == item.run_id)
        assert json.loads(row["scenario"])["sensors"] == "pose+encoder"
        direct = ev.run_one(prepared["lqr"], item)
        assert row["final_error"] == pytest.approx(direct["final_error"], rel=1e-12)
    worst = json.loads((tmp_path / "summary.json").read_text())["controllers"]["lqr"]
    show = ["sweep", "show", str(tmp_path), "--run", worst["worst_run_id"], "--no-video"]
    assert main([*show, "--no-plots", "--quiet"]) == 0
    shown = json.loads((tmp_path / "show" / worst["worst_run_id"] / "summary.json").read_text())
    row = next(r for r in rows if r["run_id"] == worst["worst_run_id"])
    assert shown["sensors"] == "pose+encoder"
    assert shown["final_error"] == pytest.approx(row["final_error"], rel=1e-12)
    assert "sensors" not in small_spec().to_dict()["run"]  # older campaigns' specs match


def test_the_shipped_lqr_design_runs_as_the_full_one():
    import pickle

    from quadmj.runs import prepare

    spec = small_spec(controllers=("lqr",), axes=(parse_axis("load_mass=0.6:1.5"),), samples=2)
    slim = ev.prepare_all(spec)["lqr"]
    full = prepare(spec.task_object(), ev.track_settings(spec, "lqr"))
    assert len(pickle.dumps(slim)) < 0.4 * len(pickle.dumps(full))
    for item in ev.run_items(spec):
        a, b = ev.run_one(slim, item), ev.run_one(full, item)
        for key in ("wall_s", "cpu_s", "sim_wall_s", "real_time_factor"):
            a.pop(key), b.pop(key)
        assert a == b


def test_a_database_without_newer_columns_resumes(tmp_path):
    """A campaign database written before ``cpu_s`` existed takes rows that carry it."""
    from quadmj.campaign.store import Store

    spec = small_spec()
    Store.open(tmp_path, spec).close()
    conn = sqlite3.connect(tmp_path / "campaign.sqlite")
    conn.execute("ALTER TABLE runs DROP COLUMN cpu_s")
    conn.commit()
    conn.close()
    row = {"run_id": "s000000-lqr", "scenario_id": 0, "controller": "lqr", "verdict": "tracked"}
    with Store.open(tmp_path, spec) as store:
        assert store.absent == {"cpu_s"}
        assert store.insert({**row, "cpu_s": 0.05, "wall_s": 0.06})
        (got,) = store.rows()
    assert got["wall_s"] == 0.06 and "cpu_s" not in got


def test_a_dead_pool_worker_loses_no_run_and_doubles_none(tmp_path):
    import functools

    spec = small_spec(controllers=("lqr",), axes=(parse_axis("load_mass=0.6:1.5"),), samples=5)
    (tmp_path / "marks").mkdir()
    evaluate = functools.partial(dying_evaluate, str(tmp_path / "marks"))
    res = sweep(spec, tmp_path / "c", executor=ProcessPool(2), plots=False, evaluate=evaluate)
    rows = check_complete(tmp_path / "c", spec)
    assert res.ran == spec.n_runs
    by_sid = {r["scenario_id"]: r for r in rows}
    assert by_sid[1]["verdict"] == "error" and "worker died 3 times" in by_sid[1]["error"]
    assert (tmp_path / "marks" / by_sid[2]["run_id"]).exists()  # its worker did die once
    assert all(r["verdict"] != "error" for sid, r in by_sid.items() if sid != 1)
    prepared = ev.prepare_all(spec)["lqr"]
    item = ev.run_items(spec)[2]  # the run redone after its worker died: the same row
    assert by_sid[2]["final_error"] == pytest.approx(ev.run_one(prepared, item)["final_error"],
                                                     rel=1e-12)  # fmt: skip


# -- Dask: a LocalCluster, and a real scheduler with two workers of which one is killed ------

pytest.importorskip("distributed")


def test_dask_local_cluster(tmp_path):
    spec = small_spec(axes=(parse_axis("load_mass=0.6:1.5"),), samples=3)
    # two runs per task: the tasks' rows are split back into runs
    res = sweep(spec, tmp_path / "dask", executor=DaskLocal(2, runs_per_task=2), plots=False)
    assert res.ran == spec.n_runs
    rows = check_complete(tmp_path / "dask", spec)
    assert len({r["worker"] for r in rows}) >= 1
    prepared = ev.prepare_all(spec)
    by_id = {r["run_id"]: r for r in rows}
    for item in ev.run_items(spec)[::3]:  # the same physics as a run in this process
        direct = ev.run_one(prepared[item.controller], item)
        assert by_id[item.run_id]["verdict"] == direct["verdict"]
        assert by_id[item.run_id]["final_error"] == pytest.approx(direct["final_error"], rel=1e-12)


def test_dask_task_whose_worker_dies_is_redone_run_by_run(tmp_path):
    """A task of three runs, one of which kills its worker: Dask gives up on the task
    (KilledWorker, at once with allowed-failures 0); its runs are redone one per task,
    and only the killer becomes an error row. (worker-saturation 1: a worker holds one
    task at a time, so that no other task dies with it.)"""
    import functools

    import dask

    spec = small_spec(controllers=("lqr",), axes=(parse_axis("load_mass=0.6:1.5"),), samples=6)
    (tmp_path / "marks").mkdir()
    for sid in (0, 2, 3, 4, 5):  # only scenario 1 kills its worker (every time)
        (tmp_path / "marks" / f"s{sid:06d}-lqr").touch()
    evaluate = functools.partial(dying_evaluate, str(tmp_path / "marks"))
    cfg = {
        "distributed.scheduler.allowed-failures": 0,
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with dask.config.set(cfg):
        ex = DaskLocal(2, runs_per_task=3)
        sweep(spec, tmp_path / "c", executor=ex, plots=False, evaluate=evaluate)
    rows = check_complete(tmp_path / "c", spec)
    bad = [r for r in rows if r["verdict"] == "error"]
    assert [r["scenario_id"] for r in bad] == [1]
    assert bad[0]["error"].startswith("KilledWorker: ")


def _held_by(dask_scheduler, name):
    """On the scheduler: the keys a worker is running."""
    ws = next(w for w in dask_scheduler.workers.values() if w.name == name)
    return [str(t.key) for t in ws.processing]


def _dask_cli(tool: str) -> list[str]:
    return [sys.executable, "-c", f"import sys; from distributed.cli.dask_{tool} import main; "
            "sys.argv[0] = 'dask'; sys.exit(main())"]  # fmt: skip


@pytest.fixture
def dask_cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes (no nanny: a killed worker stays
    dead) on loopback; yields (scheduler file, [worker processes])."""
    sched_file = tmp_path / "scheduler.json"
    here = str(pathlib.Path(__file__).parent)  # the workers import this module's helpers
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([here, os.environ.get("PYTHONPATH", "")])}
    procs = [
        subprocess.Popen(
            [*_dask_cli("scheduler"), "--host", "127.0.0.1", "--port", "0",
             "--scheduler-file", str(sched_file), "--no-dashboard"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        deadline = time.time() + 30
        while not sched_file.exists() and time.time() < deadline:
            time.sleep(0.1)
        worker_cmd = [*_dask_cli("worker"), "--scheduler-file", str(sched_file)]
        worker_cmd += ["--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard"]
        workers = [
            subprocess.Popen(
                [*worker_cmd, "--name", f"w{i}"],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for i in range(2)
        ]
        procs += workers
        from distributed import Client

        with Client(scheduler_file=str(sched_file), timeout=30) as c:
            c.wait_for_workers(2, timeout=30)
        yield sched_file, workers
    finally:
        for p in reversed(procs):
            p.kill()
            p.wait(timeout=10)


def test_scheduler_worker_killed_mid_campaign(tmp_path, dask_cluster):
    from distributed import Client

    sched_file, workers = dask_cluster
    victim = workers[0]
    spec = small_spec(controllers=("lqr",), axes=(parse_axis("load_mass=0.6:1.5"),), samples=10)
    seen: dict = {}
    with Client(scheduler_file=str(sched_file), timeout=30) as observer:

        def kill_when_busy():  # once rows arrive and w0 is running runs, kill it
            deadline = time.time() + 60
            while time.time() < deadline:
                running = observer.run_on_scheduler(_held_by, name="w0")
                if running and seen.get("rows", 0) >= 2:
                    seen["held"] = running
                    victim.send_signal(signal.SIGKILL)
                    return
                time.sleep(0.02)

        killer = threading.Thread(target=kill_when_busy, daemon=True)
        killer.start()
        res = sweep(
            spec, tmp_path, executor=DaskScheduler(str(sched_file)), plots=False,
            on_row=lambda k, row: seen.__setitem__("rows", k), evaluate=slow_evaluate,
        )  # fmt: skip
        killer.join(timeout=60)
    assert victim.wait(timeout=10) == -signal.SIGKILL
    rows = check_complete(tmp_path, spec)
    assert res.ran == spec.n_runs
    held = [k for k in seen["held"] if k.startswith("quadmj-run-")]
    assert held, "the killed worker was running nothing: the test proves nothing"
    assert all(r["verdict"] != "error" for r in rows)
    dead = f":{victim.pid}"
    redone = {key.split("-")[2] for key in held}  # quadmj-run-s000007-lqr-...
    by_id = {r["run_id"].split("-")[0]: r for r in rows}
    for sid in redone:  # what the dead worker held was run elsewhere, exactly once
        assert not by_id[sid]["worker"].endswith(dead)
        assert by_id[sid]["verdict"] != "error"
