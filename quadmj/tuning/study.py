"""``tune(spec, out_dir)``: an Optuna study over the tracking weights, validated on held-out
scenarios.

1. The study lives in Optuna's RDB storage, ``out_dir/study.sqlite`` by default (or any
   SQLAlchemy URL, ``storage=``, shared by several processes or machines). Its name is
   ``study_name``; the spec is stored in the study's user attributes, so the same command
   resumes (``trials`` is the total of finished trials, complete or pruned) and another
   spec under the same name is refused (InputError naming the differences).
2. The first trial of a new study is the starting weights (clipped into the space), so
   the best trial is never worse than the start on the training campaign.
3. Each trial draws weights (TPE by default, CMA-ES or random), builds the training
   campaign (``quadmj.campaign.CampaignSpec``: ``train_samples`` Latin-hypercube scenarios
   over ``axes``, seed ``seed``), prepares its design once and runs it through a campaign
   executor. Every ``batch`` finished runs the partial score is reported to Optuna and
   the pruner (median by default) may stop the trial.
4. The best trial's weights and the starting weights run the validation campaign
   (``val_samples`` scenarios, seed ``val_seed``, same axes): summary.json, tuned.toml,
   the plots (``quadmj.tuning.report``). Validation results are cached in
   ``out_dir/validation.json`` by the campaign's digest (the weights are in it).

Score: ``quadmj.tuning.score``. Trials run one after the other in one process (each
trial's runs are parallel in the executor); more processes on one ``storage`` run more
trials at a time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import pathlib
import time
from collections.abc import Callable, Mapping
from typing import Any

from quadmj.campaign.spec import AxisSpec, CampaignSpec, RunOptions
from quadmj.errors import InputError
from quadmj.tuning.score import FORMULA, Score, score
from quadmj.tuning.space import SearchSpace, default_space

__all__ = ["DB_NAME", "InProcess", "TuneResult", "TuneSpec", "tune", "tuned_overrides"]

DB_NAME = "study.sqlite"
SAMPLERS = ("tpe", "cmaes", "random")
PRUNERS = ("median", "none")


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """A tuning study. task, controller ("lqr" | "mpc"), axes (``quadmj.campaign``
    ``AxisSpec``s), train_samples / val_samples scenarios, seed (training draws and the
    sampler) and val_seed (held-out draws; default seed + 1), the base scenario
    (perturb, mismatch, noise) and ``run`` options as in ``sweep``; overrides: task
    settings (``--set``; ``tracking.*`` are the starting weights); space: the searched
    parameters (default ``default_space(controller)``); sampler tpe | cmaes | random;
    pruner median | none; batch: runs between intermediate reports (default a quarter
    of the training campaign)."""

    task: str = "2"
    controller: str = "lqr"
    axes: tuple[AxisSpec, ...] = ()
    train_samples: int = 16
    val_samples: int = 32
    seed: int = 0
    val_seed: int | None = None
    perturb: Mapping[str, float] | None = None
    mismatch: str = ""
    noise: float = 0.0
    run: RunOptions = dataclasses.field(default_factory=RunOptions)
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    space: SearchSpace | None = None
    sampler: str = "tpe"
    pruner: str = "median"
    batch: int | None = None

    def __post_init__(self) -> None:
        if self.controller not in ("lqr", "mpc"):
            raise InputError(f"--controller must be lqr or mpc, got {self.controller!r}")
        for name in ("train_samples", "val_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"{name} must be an integer >= 1, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.val_seed is None:
            object.__setattr__(self, "val_seed", self.seed + 1)
        if self.val_seed == self.seed:
            raise InputError("the validation seed must differ from the training seed")
        if self.sampler not in SAMPLERS:
            raise InputError(
                f"--sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}"
            )
        if self.pruner not in PRUNERS:
            raise InputError(f"--pruner must be one of {', '.join(PRUNERS)}, got {self.pruner!r}")
        if self.space is None:
            object.__setattr__(self, "space", default_space(self.controller))
        self.space.check_controller(self.controller)
        if self.batch is None:
            object.__setattr__(self, "batch", max(1, self.train_samples // 4))
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise InputError(f"batch must be an integer >= 1, got {self.batch!r}")
        object.__setattr__(self, "overrides", dict(self.overrides))
        object.__setattr__(self, "axes", tuple(self.axes))
        self.campaign(self.start_config(), validation=False)  # validates task, axes, scenarios

    # -- weights
    def base_task(self):
        from quadmj.tasks import get_task

        return get_task(self.task, self.overrides)

    def start_config(self):
        """The starting ``TrackingConfig`` with concrete Q, R, Qi (the task's Newton
        weights where ``tracking.*`` is empty)."""
        from quadmj.tracking import TrackingWeights

        task = self.base_task()
        w = TrackingWeights.from_task(task)
        return dataclasses.replace(task.tracking, Q=w.Q, R=w.R, Qi=w.Qi)

    def campaign(self, config, *, validation: bool) -> CampaignSpec:
        """The training (or validation) campaign of the weights ``config``."""
        return CampaignSpec(
            task=self.task,
            controllers=(self.controller,),
            axes=self.axes,
            samples=self.val_samples if validation else self.train_samples,
            seed=self.val_seed if validation else self.seed,
            perturb=self.perturb,
            mismatch=self.mismatch,
            noise=self.noise,
            run=self.run,
            overrides={**self.overrides, **tuned_overrides(config)},
        )

    def to_dict(self) -> dict[str, Any]:
        """Canonical JSON form: the study's identity (``trials`` is not part of it)."""
        camp = self.campaign(self.start_config(), validation=False).to_dict()
        return {
            "task": str(self.task),
            "controller": self.controller,
            "axes": camp["axes"],
            "train_samples": self.train_samples,
            "val_samples": self.val_samples,
            "seed": self.seed,
            "val_seed": self.val_seed,
            "perturb": camp["perturb"],
            "mismatch": self.mismatch,
            "noise": camp["noise"],
            "run": camp["run"],
            "overrides": camp["overrides"],
            "space": self.space.to_dict(),
            "sampler": self.sampler,
            "pruner": self.pruner,
            "batch": self.batch,
            "score": FORMULA,
        }

    @property
    def digest(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self) -> str:
        axes = " ".join(a.describe() for a in self.axes) or "no axes"
        return (
            f"task {self.task}, {self.controller}: {axes}; train {self.train_samples} "
            f"(seed {self.seed}), held-out {self.val_samples} (seed {self.val_seed}); "
            f"{len(self.space.params)} parameters, {self.sampler}, pruner {self.pruner}"
        )


def tuned_overrides(config) -> dict[str, Any]:
    """The ``tracking.*`` task overrides of a ``TrackingConfig``."""
    out: dict[str, Any] = {
        "tracking.Q": list(config.Q),
        "tracking.R": list(config.R),
        "tracking.Qi": list(config.Qi),
        "tracking.horizon": int(config.horizon),
        "tracking.terminal_scale": float(config.terminal_scale),
    }
    if config.QT:
        out["tracking.QT"] = list(config.QT)
    return out


class InProcess:
    """Runs a campaign's items one after the other in this process (``--jobs 1``): no
    worker start-up, for small studies and tests. Same interface as the campaign
    executors."""

    name = "in process"
    workers = 1

    def describe(self) -> str:
        return "in process, 1 worker"

    def run(self, evaluate, shared, items):
        from quadmj.campaign.executors import execute

        for item in items:
            yield item, execute(evaluate, shared, item)


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What ``tune`` did: the summary (summary.json), the files, the study's counts."""

    spec: TuneSpec
    out_dir: pathlib.Path
    summary: dict
    files: dict[str, pathlib.Path]
    ran_trials: int
    storage: str


# -- storage ------------------------------------------------------------------------------


def _import_optuna():
    try:
        import optuna
    except ImportError:
        raise InputError("quadmj tune needs Optuna: pip install 'quadmj[tune]'") from None
    return optuna


def open_storage(url: str):
    """Optuna's RDB storage at ``url``, with heartbeats so that a trial whose process died
    is marked failed (and retried once) by the next process that runs the study."""
    _import_optuna()
    import warnings

    from optuna import storages

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # heartbeats are "experimental" in Optuna
            if hasattr(storages, "RetryHeartbeatStaleTrialCallback"):  # Optuna >= 4.9
                cb = storages.RetryHeartbeatStaleTrialCallback(max_retry=1)
                retry = {"heartbeat_stale_trial_callback": cb}
            else:  # pragma: no cover
                retry = {"failed_trial_callback": storages.RetryFailedTrialCallback(max_retry=1)}
            return storages.RDBStorage(url, heartbeat_interval=60, grace_period=180, **retry)
    except Exception as exc:  # SQLAlchemy's ArgumentError, OperationalError, ImportError ...
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot open the study storage {url!r}: {msg}") from None


def _load_study(spec: TuneSpec, storage, name: str, sampler, pruner):
    import optuna

    from quadmj.campaign.spec import spec_differences

    study = optuna.create_study(
        study_name=name,
        storage=storage,
        sampler=sampler,
        pruner=pruner,
        direction="minimize",
        load_if_exists=True,
    )
    mine = spec.to_dict()
    stored = study.user_attrs.get("spec")
    if stored is None:
        study.set_user_attr("spec", mine)
        study.set_user_attr("digest", spec.digest)
    elif stored != json.loads(json.dumps(mine)):
        diff = spec_differences(stored, json.loads(json.dumps(mine)))
        raise InputError(
            f"study {name!r} holds another tuning spec ({'; '.join(diff)}); use another --out, "
            "--study-name or storage"
        )
    return study


def _sampler(spec: TuneSpec, seed: int, start: dict[str, float]):
    import optuna

    if spec.sampler == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise InputError("--sampler cmaes needs the cmaes package: pip install cmaes") from None
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    n = len(spec.space.params)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=min(10, n))


def _pruner(spec: TuneSpec):
    import optuna

    if spec.pruner == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=0)


def _finished(study) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


# -- one campaign -------------------------------------------------------------------------


def run_campaign(
    camp: CampaignSpec,
    executor,
    *,
    on_batch: Callable[[list[dict]], None] | None = None,
    batch: int = 1,
    on_row: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Every run of ``camp`` through ``executor`` with ``quadmj.tuning.score.evaluate``;
    ``on_batch(rows)`` after every ``batch`` rows (it may raise to stop the campaign),
    ``on_row(row)`` after each."""
    from quadmj.campaign.evaluate import prepare_all, run_items
    from quadmj.tuning.score import evaluate

    shared = prepare_all(camp)
    items = run_items(camp)
    rows: list[dict] = []
    with contextlib.closing(executor.run(evaluate, shared, items)) as results:
        for item, row in results:
            rows.append({"run_id": item.run_id, **dict(item.values), **row})
            if on_row is not None:
                on_row(rows[-1])
            if on_batch is not None and len(rows) % batch == 0 and len(rows) < len(items):
                on_batch(rows)
    rows.sort(key=lambda r: r["run_id"])
    return rows


# -- the study ----------------------------------------------------------------------------


def tune(
    spec: TuneSpec,
    out_dir: str | os.PathLike,
    *,
    trials: int,
    storage: str | None = None,
    study_name: str = "quadmj-tune",
    executor=None,
    progress: bool = False,
    plots: bool = True,
    log: Callable[[str], None] | None = None,
) -> TuneResult:
    """Run (or resume) the study up to ``trials`` finished trials, validate, write the
    outputs (module docstring). ``executor``: a campaign executor (default: a process
    pool over every core)."""
    optuna = _import_optuna()
    import warnings

    from quadmj.campaign.executors import ProcessPool
    from quadmj.io import ensure_dir
    from quadmj.runs import progress_bar
    from quadmj.tuning import report

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise InputError(f"--trials must be an integer >= 1, got {trials!r}")
    out = pathlib.Path(out_dir)
    url = storage or f"sqlite:///{(out / DB_NAME).resolve()}"
    if storage is None:
        ensure_dir(out)
    rdb = open_storage(url)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    executor = executor or ProcessPool()
    start = spec.start_config()
    start_values = spec.space.values_of(start)

    probe = _load_study(spec, rdb, study_name, None, None)
    done0 = _finished(probe)
    # A resumed process, or a second one on the same study, seeds its sampler from the
    # trials already there (running ones too) and its pid: it does not repeat the draws
    # of the first. A fresh study is seeded by spec.seed alone (reproducible).
    existing = len(probe.trials)
    salt = f"{spec.seed}:{existing}:{os.getpid()}"
    seed = int(hashlib.sha256(salt.encode()).hexdigest()[:8], 16) if existing else spec.seed
    study = _load_study(spec, rdb, study_name, _sampler(spec, seed, start_values), _pruner(spec))
    if not study.trials:
        study.enqueue_trial(start_values, user_attrs={"start": True}, skip_if_exists=True)
    ensure_dir(out)

    n_train = spec.train_samples
    bar = progress_bar(progress, desc="tune", total=trials, unit="trial")
    bar.update(min(done0, trials))
    ran = 0
    t_study = time.perf_counter()

    def objective(trial) -> float:
        values = {p.name: p.suggest(trial) for p in spec.space.params}
        config = spec.space.apply(start, values)
        camp = spec.campaign(config, validation=False)

        def on_batch(rows):
            s = score(rows)
            trial.report(s.score, len(rows))
            bar.set_postfix_str(f"trial {trial.number}: {len(rows)}/{n_train} runs, {s.score:.3g}")
            if trial.should_prune():
                trial.set_user_attr("pruned_at", len(rows))
                raise optuna.TrialPruned(f"partial score {s.score:.4g} after {len(rows)} runs")

        t0 = time.perf_counter()
        rows = run_campaign(camp, executor, on_batch=on_batch, batch=spec.batch)
        s = score(rows)
        for k, v in s.to_dict().items():
            trial.set_user_attr(k, v)
        trial.set_user_attr("wall_s", time.perf_counter() - t0)
        return s.score

    def after(study_, trial) -> None:
        nonlocal ran
        ran += 1
        bar.update(1)
        try:
            best = f"best {study_.best_value:.4g} (#{study_.best_trial.number})"
        except ValueError:
            best = "no complete trial yet"
        bar.set_postfix_str(best)
        if log is not None:
            log(f"trial {trial.number} {trial.state.name.lower()} {trial.value or ''} {best}")

    try:
        if done0 < trials:
            from optuna.study import MaxTrialsCallback
            from optuna.trial import TrialState

            stop = MaxTrialsCallback(trials, states=(TrialState.COMPLETE, TrialState.PRUNED))
            study.optimize(
                objective, n_trials=trials - done0, callbacks=[after, stop], catch=(RuntimeError,)
            )
    finally:
        bar.close()
    wall_study = time.perf_counter() - t_study
    try:
        best = study.best_trial
    except ValueError:
        raise RuntimeError("no trial of the study completed; nothing to validate") from None
    best_config = spec.space.apply(start, {k: best.params[k] for k in spec.space.names})

    t0 = time.perf_counter()
    cache_path = out / "validation.json"
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    val: dict[str, tuple[Score, list[dict]]] = {}
    camps = {"baseline": spec.campaign(start, validation=True)}
    camps["tuned"] = spec.campaign(best_config, validation=True)
    todo = {c.digest for c in camps.values()} - set(cache)
    bar = progress_bar(progress, desc="held-out", total=len(todo) * spec.val_samples, unit="run")
    try:
        for label, camp in camps.items():
            if camp.digest not in cache:
                cache[camp.digest] = run_campaign(camp, executor, on_row=lambda _r: bar.update(1))
            rows = cache[camp.digest]
            val[label] = (score(rows), rows)
    finally:
        bar.close()
    from quadmj.io import save_json

    save_json(cache_path, cache)
    wall_val = time.perf_counter() - t0
    summary = _summary(spec, study, best, start, best_config, val, url, study_name,
                       wall_study, wall_val, ran, executor)  # fmt: skip
    files = {"study": out / DB_NAME} if storage is None else {}
    files["validation"] = cache_path
    files["tuned"] = report.write_tuned_toml(out / "tuned.toml", best_config, summary)
    files["summary"] = save_json(out / "summary.json", summary)
    if plots:
        files.update(report.write_plots(out, study, val, spec))
    return TuneResult(spec, out, summary, files, ran, url)


def _summary(spec, study, best, start, best_config, val, url, name, wall_study, wall_val, ran,
             executor) -> dict[str, Any]:  # fmt: skip
    from optuna.trial import TrialState

    def part(s: Score) -> dict:
        return {
            "score": s.score,
            "success_rate": s.success_rate,
            "error_p90": s.error_p90,
            "effort": s.effort,
            "tail_error_p90": s.tail_error_p90,
            "runs": s.runs,
            "failures": s.failures,
        }

    b, t = val["baseline"][0], val["tuned"][0]
    counts = {
        st.name.lower(): len(study.get_trials(deepcopy=False, states=(st,)))
        for st in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING)
    }
    walls = [tr.user_attrs.get("wall_s") for tr in study.trials if tr.user_attrs.get("wall_s")]
    return {
        "baseline": part(b),
        "tuned": part(t),
        "improvement": (b.score - t.score) / b.score if b.score > 0 else None,
        "score_formula": FORMULA,
        "error_metric": "error_p90: 90th percentile of the runs' RMS position error [m] "
        "(diverged runs 1 m); tail_error_p90: of the max error over the verdict window",
        "best_trial": best.number,
        "best_params": dict(best.params),
        "best_train": {k: best.user_attrs.get(k) for k in ("score", "success_rate", "error_p90")},
        "start_params": spec.space.values_of(start),
        "start_weights": _weights_dict(start),
        "tuned_weights": _weights_dict(best_config),
        "trials": {"total": len(study.trials), **counts, "ran_now": ran},
        "wall_s": {
            "study_now": wall_study,
            "validation": wall_val,
            "trials_sum": float(sum(walls)),
        },
        "executor": executor.describe(),
        "study": name,
        "storage": url,
        "spec": spec.to_dict(),
        "description": spec.describe(),
    }


def _weights_dict(config) -> dict[str, Any]:
    return {k.removeprefix("tracking."): v for k, v in tuned_overrides(config).items()}
