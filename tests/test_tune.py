"""quadmj tune: a small study improves bad weights on held-out scenarios, resumes, prunes,
refuses bad input with exit 2, and its tuned.toml round-trips through track --config."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("optuna")

from quadmj.campaign.spec import RunOptions, parse_axis
from quadmj.cli import main
from quadmj.errors import InputError
from quadmj.tuning.score import score
from quadmj.tuning.space import Param, default_space, parse_param
from quadmj.tuning.study import InProcess, TuneSpec, tune

BAD = {"tracking.Q": "1,1,1,1,1,1,1,1", "tracking.R": "100,100", "tracking.Qi": "1,1"}
SHORT = RunOptions(sim_duration=4.0, tol_window=2.0)
CLI_SHORT = ["--sim-duration", "4", "--tol-window", "2", "--jobs", "1", "--quiet"]


def _spec(**kw) -> TuneSpec:
    base = dict(
        axes=(parse_axis("load_mass=0.5:1.6"),),
        train_samples=3,
        val_samples=3,
        run=SHORT,
        overrides=BAD,
    )
    return TuneSpec(**{**base, **kw})


def test_small_study_improves_bad_weights_on_held_out_scenarios(tmp_path):
    res = tune(_spec(), tmp_path, trials=6, executor=InProcess())
    s = res.summary
    assert s["trials"]["complete"] + s["trials"]["pruned"] == 6
    # the first trial is the starting point; the held-out campaign has its own draws
    assert s["start_params"]["Q.xp"] == pytest.approx(10.0)  # 1 clipped into 10..1e5
    assert s["spec"]["val_seed"] != s["spec"]["seed"]
    b, t = s["baseline"], s["tuned"]
    assert t["score"] < 0.7 * b["score"], (b, t)
    assert t["success_rate"] >= b["success_rate"]
    assert s["improvement"] == pytest.approx((b["score"] - t["score"]) / b["score"])
    # the summary's scores are the documented formula over the stored held-out rows
    cache = json.loads((tmp_path / "validation.json").read_text())
    assert len(cache) == 2 and all(len(rows) == 3 for rows in cache.values())
    scores = sorted(score(rows).score for rows in cache.values())
    assert scores == pytest.approx(sorted([b["score"], t["score"]]))
    for name in ("tuned", "summary", "optimization_history", "error_cdf", "study"):
        assert res.files[name].is_file(), name


def test_resume_keeps_earlier_trials_and_other_spec_is_refused(tmp_path):
    import optuna

    spec = _spec(pruner="none", overrides={}, sampler="cmaes")  # CMA-ES resumes too
    tune(spec, tmp_path, trials=2, executor=InProcess(), plots=False)
    url = f"sqlite:///{tmp_path / 'study.sqlite'}"
    before = optuna.load_study(study_name="quadmj-tune", storage=url).trials
    # resumed through --storage URL pointing at the same database
    res = tune(spec, tmp_path, trials=3, storage=url, executor=InProcess(), plots=False)
    after = optuna.load_study(study_name="quadmj-tune", storage=url).trials
    assert res.ran_trials == 1 and len(after) == 3
    for a, b in zip(before, after):
        assert (a.number, a.params, a.value) == (b.number, b.params, b.value)
    # the same total again runs nothing
    assert tune(spec, tmp_path, trials=3, executor=InProcess(), plots=False).ran_trials == 0
    with pytest.raises(InputError, match="train_samples 3 -> 4"):
        tune(
            _spec(pruner="none", overrides={}, sampler="cmaes", train_samples=4), tmp_path, trials=3
        )


def test_pruner_stops_hopeless_trials_from_partial_campaigns(tmp_path):
    import optuna

    spec = _spec(train_samples=3, batch=1, run=RunOptions(sim_duration=2.0, tol_window=1.0),
                 space=default_space("lqr").with_params([Param("Qi", 0.1, 1e6)]))  # fmt: skip
    res = tune(spec, tmp_path, trials=9, executor=InProcess(), plots=False)
    study = optuna.load_study(study_name="quadmj-tune", storage=res.storage)
    pruned = [t for t in study.trials if t.state == optuna.trial.TrialState.PRUNED]
    assert pruned, "no trial was pruned"
    for t in pruned:  # stopped before the end of the 3-run campaign
        assert max(t.intermediate_values) < 3


def test_bad_spec_or_storage_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    base = ["tune", "--vary", "load_mass=0.5:1.6", "--train-samples", "2", "--out", str(out)]
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text('[space]\n"Q.xp" = "100:10"\n')
    cases = [
        ["--param", "Q.zz=1:10"],
        ["--param", "Qi=10:1"],
        ["--param", "terminal_scale=1:2"],  # an MPC parameter for the LQR
        ["--space", str(bad_toml)],
        ["--storage", "nosuchdb://x/y"],
        ["--set", "tracking.R=1"],
        ["--vary", "nosuchaxis=0:1"],
        ["--val-seed", "0"],
    ]
    for extra in cases:
        assert main([*base, *extra, *CLI_SHORT]) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("quadmj tune: error:") and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
    with pytest.raises(InputError, match="log scale"):
        parse_param("Q.xp=0:10")


def test_tuned_toml_round_trips_through_track_config(tmp_path):
    out = tmp_path / "tune"
    args = ["tune", "--vary", "load_mass=0.5:1.6", "--train-samples", "2", "--val-samples",
            "2", "--trials", "2", "--pruner", "none", "--seed", "3", "--no-plots", "--out",
            str(out)]  # fmt: skip
    assert main([*args, *CLI_SHORT]) == 0
    summary = json.loads((out / "summary.json").read_text())
    from quadmj.tasks import get_task, load_overrides

    cfg = get_task("2", load_overrides(out / "tuned.toml")).tracking
    w = summary["tuned_weights"]
    assert (cfg.Q, cfg.R, cfg.Qi) == (tuple(w["Q"]), tuple(w["R"]), tuple(w["Qi"]))  # exact
    assert (
        cfg.Q != (1000.0, 2000.0, 5.0, 5.0, 40.0, 40.0, 20.0, 100.0) or summary["best_trial"] == 0
    )
    # track --config tuned.toml flies with exactly those weights
    track = tmp_path / "track"
    code = main(["track", "--config", str(out / "tuned.toml"), "--sim-duration", "3", "--no-ics",
                 "--no-video", "--quiet", "--out", str(track)])  # fmt: skip
    assert code in (0, 1)
    from quadmj.runs import TrackSettings, prepare, simulate
    from quadmj.tuning.study import tuned_overrides

    task = get_task("2", tuned_overrides(cfg))
    ref = simulate(prepare(task, TrackSettings(ics=(), duration=3.0))).closed_loop
    u = np.load(track / "closed_loop.npz")["u"]
    np.testing.assert_array_equal(u, ref.u)
    default = simulate(prepare(get_task("2"), TrackSettings(ics=(), duration=3.0))).closed_loop
    if summary["best_trial"] != 0:
        assert np.abs(default.u - ref.u).max() > 1e-6
