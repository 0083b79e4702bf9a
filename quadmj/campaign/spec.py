"""Campaign specification: what is varied, how it is sampled, how each run is set up.

A campaign runs every *controller* on every *scenario*; a scenario is one point of the
varied axes on top of the base scenario (``perturb``, ``mismatch``, ``noise`` of ``track``).

Axes (``NAME=LO:HI`` or ``NAME=a,b,c``):

  NAME=LO:HI     a uniform range: the ``samples`` draws of all range axes together form a
                 scrambled Latin hypercube (``scipy.stats.qmc.LatinHypercube``, seeded by
                 ``seed``): each axis's range is cut into ``samples`` equal strata and every
                 stratum holds exactly one draw, for any ``samples`` (Sobol would need a
                 power of two to keep its balance). LO < HI (for a constant: NAME=a).
  NAME=a,b,c     a grid axis: every value is combined with every other grid axis's values
                 and with every range draw (scenarios = product of grid sizes x samples).

Names come from ``AXES`` (extensible with ``register_axis``): every ``quadmj.variants.
Mismatch`` field (scales, air, wind, gusts, lag, ``seed`` = the gust phases), every initial
offset of ``--perturb`` (``quadmj.model.STATE_NAMES``; a varied offset replaces the base
one), ``noise`` (sensor noise std on every state), ``noise_seed`` and, with output
feedback (``RunOptions.sensors``), ``sensor_noise`` (a scale on every sensor noise std).

Common random numbers: scenarios do not depend on the controllers, so every controller
faces exactly the same draws; each scenario also carries a ``scenario_seed`` (from
``numpy.random.SeedSequence(seed)``), used for its sensor noise unless ``noise_seed`` is an
axis, so noisy runs differ from scenario to scenario but not from controller to controller.

TOML (``quadmj sweep SPEC.toml``): top-level keys ``task``, ``controllers`` (list or
"lqr,mpc"), ``samples``, ``seed``, ``out``, ``perturb``, ``mismatch`` (strings as on the
CLI), ``noise``; a table ``[vary]`` whose values are "LO:HI", "a,b,c", a list (grid) or
``{lo = .., hi = ..}``; a table ``[run]`` with the run options (``RunOptions`` fields);
a table ``[set]`` of task overrides (as ``--set``; nested tables become dotted keys).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import pathlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from quadmj.errors import InputError

__all__ = [
    "AXES",
    "AxisKind",
    "AxisSpec",
    "CampaignSpec",
    "RunOptions",
    "ScenarioPoint",
    "load_spec_file",
    "parse_axis",
    "register_axis",
]

CONTROLLERS = ("lqr", "mpc")


# -- the axis registry --------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AxisKind:
    """A nameable axis. ``apply(fields, value)`` writes the value into the scenario's
    fields (a dict with keys "perturb" {state: offset}, "mismatch" {field: value},
    "noise" float, "noise_seed" int, and whatever later axes add). ``integer``: values
    are rounded to int (seeds). ``lower``: the smallest valid value (None: any).
    ``positive``: values must be > lower (scale factors)."""

    name: str
    apply: Callable[[dict, float], None]
    doc: str
    integer: bool = False
    lower: float | None = None
    positive: bool = False

    def check(self, value: float) -> None:
        if self.lower is not None and (
            value <= self.lower if self.positive else value < self.lower
        ):
            op = ">" if self.positive else ">="
            raise InputError(f"axis {self.name} must be {op} {self.lower:g}, got {value:g}")


AXES: dict[str, AxisKind] = {}

#: Column names of the runs table that an axis may not take.
RESERVED = frozenset(
    """run_id scenario_id controller scenario_seed scenario verdict reasons status message
    final_error rms_error max_error tail_error settling_time_s wall_s sim_wall_s steps
    real_time_factor solve_ms_p50 solve_ms_p99 solve_ms_max qp_failures deadline_misses
    saturation_share max_limit_excess swing_max error worker finished_at""".split()
)


def register_axis(kind: AxisKind) -> AxisKind:
    """Add an axis to ``AXES`` (e.g. the sensor and estimator settings of later modules)."""
    if kind.name in RESERVED or not kind.name.isidentifier():
        raise ValueError(f"axis name {kind.name!r} is reserved or not an identifier")
    AXES[kind.name] = kind
    return kind


def _mismatch_setter(name: str):
    def apply(fields: dict, value: float) -> None:
        fields["mismatch"][name] = int(value) if name == "seed" else float(value)

    return apply


def _perturb_setter(name: str):
    def apply(fields: dict, value: float) -> None:
        fields["perturb"][name] = float(value)

    return apply


def _set(key: str, cast):
    def apply(fields: dict, value: float) -> None:
        fields[key] = cast(value)

    return apply


def _register_defaults() -> None:
    from quadmj.model import STATE_NAMES
    from quadmj.variants import _SCALES, Mismatch

    for f in dataclasses.fields(Mismatch):
        scale = f.name in _SCALES
        register_axis(
            AxisKind(
                f.name,
                _mismatch_setter(f.name),
                f"Mismatch.{f.name}" + (" (scale factor)" if scale else ""),
                integer=f.name == "seed",
                lower=None if f.name == "wind" else 0.0,
                positive=scale or f.name == "gust_period",
            )
        )
    for name in STATE_NAMES:
        register_axis(AxisKind(name, _perturb_setter(name), f"initial offset of {name} from x*_0"))
    register_axis(AxisKind("noise", _set("noise", float), "sensor noise std", lower=0.0))
    register_axis(
        AxisKind(
            "sensor_noise",
            _set("sensor_noise_scale", float),
            "scale of every sensor noise std of the output feedback (run.sensors)",
            lower=0.0,
        )
    )
    register_axis(
        AxisKind("noise_seed", _set("noise_seed", int), "sensor noise seed", integer=True)
    )


_register_defaults()


# -- axes -----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AxisSpec:
    """One varied name: a range [lo, hi] (``values`` None) or a grid (``values``)."""

    name: str
    lo: float | None = None
    hi: float | None = None
    values: tuple[float, ...] | None = None

    @property
    def is_grid(self) -> bool:
        return self.values is not None

    @property
    def kind(self) -> AxisKind:
        return AXES[self.name]

    def describe(self) -> str:
        if self.is_grid:
            return f"{self.name}=" + ",".join(f"{v:g}" for v in self.values)
        return f"{self.name}={self.lo:g}:{self.hi:g}"

    def to_dict(self) -> dict:
        if self.is_grid:
            return {"name": self.name, "values": list(self.values)}
        return {"name": self.name, "lo": self.lo, "hi": self.hi}


def _number(text: Any, what: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{what} must be finite, got {text!r}")
    return value


def parse_axis(text: str | None = None, *, name: str | None = None, value: Any = None) -> AxisSpec:
    """``"load_mass=0.5:1.6"`` or ``"rotor_arm=0.8,1,1.2"`` (or name and a TOML value:
    "LO:HI", "a,b,c", a list, {lo, hi}) -> AxisSpec; InputError on unknown names, empty
    or reversed ranges, bad numbers."""
    if text is not None:
        name, sep, value = text.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"--vary expects NAME=LO:HI or NAME=a,b,c, got {text!r}")
    assert name is not None
    if name not in AXES:
        raise InputError(f"unknown axis {name!r}; valid: {', '.join(AXES)}")
    kind = AXES[name]
    if isinstance(value, Mapping):
        if set(value) != {"lo", "hi"}:
            raise InputError(f"axis {name}: a table needs exactly lo and hi, got {dict(value)}")
        value = f"{value['lo']}:{value['hi']}"
    if isinstance(value, (list, tuple)):
        value = ",".join(str(v) for v in value)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = str(value)
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"axis {name} needs LO:HI or a,b,c, got {value!r}")
    value = value.strip()
    if ":" in value:
        lo_s, _, hi_s = value.partition(":")
        lo = _number(lo_s, f"axis {name} LO")
        hi = _number(hi_s, f"axis {name} HI")
        if lo > hi:
            raise InputError(f"axis {name}: LO > HI ({lo:g} > {hi:g}); write {name}=LO:HI")
        if lo == hi:
            raise InputError(
                f"axis {name}: empty range {lo:g}:{hi:g}; for a constant write {name}={lo:g}"
            )
        kind.check(lo)
        kind.check(hi)
        if kind.integer:
            if lo != int(lo) or hi != int(hi):
                raise InputError(f"axis {name} takes integers, got {value!r}")
        return AxisSpec(name, lo=lo, hi=hi)
    parts = [p for p in value.split(",") if p.strip()]
    if not parts:
        raise InputError(f"axis {name}: empty list of values")
    values = tuple(_number(p, f"axis {name} value") for p in parts)
    for v in values:
        kind.check(v)
        if kind.integer and v != int(v):
            raise InputError(f"axis {name} takes integers, got {v:g}")
    if len(set(values)) != len(values):
        raise InputError(f"axis {name}: repeated values in {value!r}")
    return AxisSpec(name, values=values)


# -- run options and the spec ------------------------------------------------------------

#: Run options added after campaigns were first stored, with their defaults: a spec
#: leaves them out of ``to_dict`` at these values, so older databases still match.
_LATER_RUN_OPTIONS = {"sensors": None, "estimator": "ekf", "sensor_noise": "", "process_noise": ""}


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How each run is set up (as ``quadmj track``). plant: mujoco | model; model_path:
    MJCF of the MuJoCo plant; rotor_limits: rotors in [0, F_max] (False: the report's
    unlimited rotors); anti_windup, integral, terminal: the tracking design; horizon,
    mpc_weights, qp (daqp | osqp), mpc_bounds (rotor | report), relinearize: MPC;
    qp_budget [ms]: the MPC's wall-clock budget per QP (None, the campaign default: no
    budget, so that verdicts do not depend on how loaded the machine running a run is;
    a number judges the MPC under that real-time budget, machine-dependent);
    sim_duration [s] (None: the whole trajectory); tol [m] and
    tol_window [s]: the verdict (tracked when the position error stays <= tol over the
    last tol_window seconds); sensors (None: the true state; else a
    ``quadmj.sensors.SENSOR_SETS`` name), estimator (ekf | iekf | none), sensor_noise and
    process_noise (NAME=VALUE,... as ``track``'s flags): output feedback, as
    ``track --sensors``."""

    plant: str = "mujoco"
    model_path: str | None = None
    rotor_limits: bool = True
    anti_windup: bool = True
    integral: bool = True
    terminal: str = "dare"
    horizon: int = 20
    mpc_weights: str = "tracking"
    qp: str = "daqp"
    mpc_bounds: str = "rotor"
    relinearize: bool = False
    qp_budget: float | None = None
    sim_duration: float | None = None
    tol: float = 0.005
    tol_window: float = 5.0
    sensors: str | None = None
    estimator: str = "ekf"
    sensor_noise: str = ""
    process_noise: str = ""

    def __post_init__(self) -> None:
        from quadmj.estimation import ProcessNoise, check_output_feedback
        from quadmj.sensors import SensorNoise

        check_output_feedback(self.sensors, self.estimator)
        for name, kind in (("sensor_noise", SensorNoise), ("process_noise", ProcessNoise)):
            if not isinstance(getattr(self, name), str):
                raise InputError(f"{name} must be NAME=VALUE,... text, got {getattr(self, name)!r}")
            kind.parse(getattr(self, name) or None)
        if self.qp not in ("daqp", "osqp"):
            raise InputError(f"qp must be daqp or osqp, got {self.qp!r}")
        if self.mpc_bounds not in ("rotor", "report"):
            raise InputError(f"mpc_bounds must be rotor or report, got {self.mpc_bounds!r}")
        if self.qp_budget is not None and not (
            isinstance(self.qp_budget, (int, float)) and 0 < self.qp_budget < math.inf
        ):
            raise InputError(f"qp_budget must be a positive number of ms, got {self.qp_budget!r}")
        for name in ("rotor_limits", "anti_windup", "integral", "relinearize"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.plant not in ("mujoco", "model"):
            raise InputError(f"plant must be mujoco or model, got {self.plant!r}")
        if self.terminal not in ("dare", "QT"):
            raise InputError(f"terminal must be dare or QT, got {self.terminal!r}")
        if self.mpc_weights not in ("tracking", "report"):
            raise InputError(f"mpc_weights must be tracking or report, got {self.mpc_weights!r}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise InputError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        for name in ("sim_duration", "tol", "tol_window"):
            v = getattr(self, name)
            if v is None and name == "sim_duration":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < math.inf):
                raise InputError(f"{name} must be a positive number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.model_path is not None:
            if not pathlib.Path(self.model_path).is_file():
                raise InputError(f"model file not found: {self.model_path}")
            object.__setattr__(self, "model_path", str(pathlib.Path(self.model_path).resolve()))


@dataclasses.dataclass(frozen=True)
class ScenarioPoint:
    """One scenario: its id (0..n-1), the axis values {name: value} and its seed."""

    scenario_id: int
    values: Mapping[str, float]
    scenario_seed: int


@dataclasses.dataclass(frozen=True)
class CampaignSpec:
    """A campaign (see the module docstring). ``overrides``: task settings (``--set``)."""

    task: str = "2"
    controllers: tuple[str, ...] = CONTROLLERS
    axes: tuple[AxisSpec, ...] = ()
    samples: int = 16
    seed: int = 0
    perturb: Mapping[str, float] | None = None
    mismatch: str = ""
    noise: float = 0.0
    run: RunOptions = dataclasses.field(default_factory=RunOptions)
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        from quadmj.sim import parse_perturbation
        from quadmj.tasks import get_task
        from quadmj.variants import Mismatch

        ctrls = tuple(self.controllers)
        if not ctrls:
            raise InputError("--controllers needs at least one of lqr, mpc")
        for c in ctrls:
            if c not in CONTROLLERS:
                raise InputError(f"unknown controller {c!r}; valid: {', '.join(CONTROLLERS)}")
        if len(set(ctrls)) != len(ctrls):
            raise InputError(f"repeated controller in {','.join(ctrls)}")
        object.__setattr__(self, "controllers", ctrls)
        names = [a.name for a in self.axes]
        if len(set(names)) != len(names):
            raise InputError(f"an axis is varied twice: {', '.join(names)}")
        object.__setattr__(self, "axes", tuple(self.axes))
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 1:
            raise InputError(f"samples must be an integer >= 1, got {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {self.seed!r}")
        perturb = {"alpha": 0.3, "theta": 0.25} if self.perturb is None else self.perturb
        object.__setattr__(self, "perturb", parse_perturbation(perturb))
        Mismatch.parse(self.mismatch)  # validates
        object.__setattr__(self, "noise", _number(self.noise, "noise"))
        if self.noise < 0:
            raise InputError(f"noise must be >= 0, got {self.noise:g}")
        object.__setattr__(self, "overrides", dict(self.overrides))
        get_task(self.task, self.overrides)  # unknown task or bad override: InputError now
        if "sensor_noise" in names and self.run.sensors is None:
            raise InputError(
                "the sensor_noise axis scales the noise of the output feedback's sensors: "
                "give run.sensors (--sensors full|pose+encoder|pose+imu)"
            )
        # Every scenario must be a valid plant: build them all now (cheap), not in a worker.
        lagged = [p for p in self.scenarios() if self.scenario(p).mismatch.actuator_lag > 0]
        if lagged and self.run.plant == "mujoco":  # a lag the model's integrator can take
            from quadmj.twin import load_spec
            from quadmj.variants import check_lag

            option = load_spec(self.run.model_path).option
            for point in lagged:
                try:
                    check_lag(self.scenario(point).mismatch, option.timestep, option.integrator)
                except InputError as exc:
                    values = ", ".join(f"{k}={v:g}" for k, v in point.values.items())
                    raise InputError(f"scenario {values} is not a valid plant: {exc}") from None

    # -- sampling
    @property
    def range_axes(self) -> tuple[AxisSpec, ...]:
        return tuple(a for a in self.axes if not a.is_grid)

    @property
    def grid_axes(self) -> tuple[AxisSpec, ...]:
        return tuple(a for a in self.axes if a.is_grid)

    @property
    def draws(self) -> int:
        """Range draws per grid point: ``samples`` if any axis is a range, else 1."""
        return self.samples if self.range_axes else 1

    @property
    def n_scenarios(self) -> int:
        return self.draws * math.prod(len(a.values) for a in self.grid_axes)

    @property
    def n_runs(self) -> int:
        return self.n_scenarios * len(self.controllers)

    def scenarios(self) -> list[ScenarioPoint]:
        """Every scenario point, in a fixed order (grid-major, then the draws)."""
        from scipy.stats import qmc

        ranges = self.range_axes
        if ranges:
            unit = qmc.LatinHypercube(d=len(ranges), rng=np.random.default_rng(self.seed)).random(
                self.samples
            )
            lo = np.array([a.lo for a in ranges])
            hi = np.array([a.hi for a in ranges])
            draws = lo + unit * (hi - lo)
        else:
            draws = np.zeros((1, 0))
        seeds = np.random.SeedSequence(self.seed).generate_state(self.n_scenarios, np.uint32)
        grids = self.grid_axes
        out = []
        k = 0
        for combo in itertools.product(*(a.values for a in grids)):
            for row in draws:
                values: dict[str, float] = {}
                for a, v in zip(grids, combo):
                    values[a.name] = v
                for a, v in zip(ranges, row):
                    values[a.name] = float(round(v)) if a.kind.integer else float(v)
                ordered = {a.name: values[a.name] for a in self.axes}
                out.append(ScenarioPoint(k, ordered, int(seeds[k])))
                k += 1
        return out

    def scenario(self, point: ScenarioPoint):
        """The ``quadmj.sim.Scenario`` of a point: the base scenario with its values."""
        from quadmj.sensors import SensorNoise
        from quadmj.sim import Scenario
        from quadmj.variants import Mismatch

        base = Mismatch.parse(self.mismatch)
        fields: dict[str, Any] = {
            "perturb": dict(self.perturb),
            "mismatch": dataclasses.asdict(base),
            "noise": self.noise,
            "noise_seed": point.scenario_seed,
            "sensor_noise_scale": 1.0,
        }
        for name, value in point.values.items():
            AXES[name].apply(fields, value)
        r = self.run
        try:
            return Scenario(
                perturb=fields["perturb"],
                mismatch=Mismatch(**fields["mismatch"]),
                noise_std=fields["noise"],
                seed=fields["noise_seed"],
                sensors=r.sensors,
                estimator=r.estimator,
                sensor_noise=SensorNoise.parse(r.sensor_noise or None).scaled(
                    fields["sensor_noise_scale"]
                ),
                process_noise=r.process_noise or None,
            )
        except InputError as exc:
            values = ", ".join(f"{k}={v:g}" for k, v in point.values.items())
            raise InputError(f"scenario {values} is not a valid plant: {exc}") from None

    # -- identity
    def to_dict(self) -> dict[str, Any]:
        """A canonical JSON-friendly form (what the database stores and compares)."""
        return {
            "task": str(self.task),
            "controllers": list(self.controllers),
            "axes": [a.to_dict() for a in self.axes],
            "samples": self.samples,
            "seed": self.seed,
            "perturb": dict(self.perturb),
            "mismatch": self.mismatch,
            "noise": self.noise,
            "run": {
                k: v
                for k, v in dataclasses.asdict(self.run).items()
                if k not in _LATER_RUN_OPTIONS or v != _LATER_RUN_OPTIONS[k]
            },
            "overrides": {k: _plain(v) for k, v in sorted(self.overrides.items())},
        }

    @property
    def digest(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CampaignSpec:
        data = dict(data)
        axes = tuple(
            AxisSpec(a["name"], values=tuple(a["values"]))
            if "values" in a
            else AxisSpec(a["name"], lo=a["lo"], hi=a["hi"])
            for a in data.pop("axes", ())
        )
        run = RunOptions(**data.pop("run", {}))
        return cls(axes=axes, run=run, controllers=tuple(data.pop("controllers")), **data)

    def task_object(self):
        from quadmj.tasks import get_task

        return get_task(self.task, self.overrides)

    def describe(self) -> str:
        axes = " ".join(a.describe() for a in self.axes) or "no axes"
        return (
            f"task {self.task}, {','.join(self.controllers)}: {axes}; "
            f"{self.n_scenarios} scenarios, {self.n_runs} runs"
        )


def _plain(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def spec_differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Human-readable differences between two ``CampaignSpec.to_dict()`` forms."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{d}" for d in spec_differences(a, b)]
        elif a != b:
            out.append(f"{key} {json.dumps(a)} -> {json.dumps(b)}")
    return out


# -- TOML ---------------------------------------------------------------------------------


def load_spec_file(path: str | os.PathLike) -> tuple[CampaignSpec, str | None]:
    """Read a campaign TOML (see the module docstring) -> (spec, out folder or None);
    a missing, binary or malformed file is an InputError naming it (``quadmj.files``)."""
    from quadmj.files import load_toml

    data = load_toml(
        path, "a campaign spec (TOML: task, controllers, samples, [vary], [run], [set])"
    )
    return spec_from_mapping(data, where=str(path))


def spec_from_mapping(data: Mapping[str, Any], *, where: str = "spec") -> tuple[CampaignSpec, Any]:
    known = {
        "task", "controllers", "samples", "seed", "out", "perturb", "mismatch", "noise",
        "vary", "run", "set",
    }  # fmt: skip
    unknown = sorted(set(data) - known)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; valid: {sorted(known)}")
    vary = data.get("vary", {})
    if not isinstance(vary, Mapping):
        raise InputError(f"{where}: [vary] must be a table of NAME = range or values")
    axes = tuple(parse_axis(name=k, value=v) for k, v in vary.items())
    run = data.get("run", {})
    if not isinstance(run, Mapping):
        raise InputError(f"{where}: [run] must be a table")
    fields = {f.name for f in dataclasses.fields(RunOptions)}
    bad = sorted(set(run) - fields)
    if bad:
        raise InputError(
            f"{where}: unknown [run] option(s) {', '.join(bad)}; valid: {sorted(fields)}"
        )
    overrides: dict[str, Any] = {}

    def flatten(prefix: str, table: Mapping) -> None:
        for k, v in table.items():
            if isinstance(v, Mapping):
                flatten(f"{prefix}{k}.", v)
            else:
                overrides[f"{prefix}{k}"] = v

    flatten("", data.get("set", {}))
    ctrls = data.get("controllers", CONTROLLERS)
    if isinstance(ctrls, str):
        ctrls = tuple(c.strip() for c in ctrls.split(",") if c.strip())
    perturb = data.get("perturb")
    spec = CampaignSpec(
        task=str(data.get("task", "2")),
        controllers=tuple(ctrls),
        axes=axes,
        samples=data.get("samples", 16),
        seed=data.get("seed", 0),
        perturb=perturb,
        mismatch=str(data.get("mismatch", "")),
        noise=data.get("noise", 0.0),
        run=RunOptions(**run),
        overrides=overrides,
    )
    return spec, data.get("out")


def parse_controllers(text: str | Sequence[str]) -> tuple[str, ...]:
    if isinstance(text, str):
        return tuple(c.strip() for c in text.split(",") if c.strip())
    return tuple(text)
