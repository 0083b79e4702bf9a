"""The task registry: the report's three problems with their settings, overridable.

  "1"        step reference, 10 s (TT = 1000), step weights
  "2"        smooth (poly5) reference, 30 s (TT = 3000), smooth weights
  "doubles"  double S reference, 30 s (TT = 3000), smooth weights

All: dt = 0.01 s, equilibria (xp, yp) = (0, 0) -> (2, 1), x0 = the first reference sample,
initial guess = hover at the first equilibrium, velocity references zero ("report" mode),
Newton with the conventional Armijo constant c = 1e-4 (``armijo = "report"`` selects the
report's c = 0.5). ``get_task(name, overrides)`` returns a frozen, validated ``Task``;
overrides are ``key=value`` pairs (from Python, the CLI's ``--set`` or a TOML file), with
nested keys for the Newton options and the parameters: ``newton.rtol=1e-12``,
``params.m=0.05``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from quadmj.checks import NU, NX, check_dt, diagonal_weights, float_tuple
from quadmj.cost import TrackingCost
from quadmj.discrete import EulerQuadrotor
from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.newton import NewtonOptions, quasi_static_guess
from quadmj.params import Params
from quadmj.reference import REFERENCE_KINDS, VELOCITY_MODES, Reference, build_reference
from quadmj.tracking import TrackingConfig

__all__ = ["TASKS", "Problem", "Task", "get_task", "load_overrides", "task_names"]

STEP_WEIGHTS = {
    "Q": (100.0, 100.0, 100.0, 100.0, 10.0, 10.0, 10.0, 10.0),
    "R": (0.01, 0.01),
    "QT": (10.0, 100.0, 1000.0, 1000.0, 10.0, 10.0, 10.0, 10.0),
}
SMOOTH_WEIGHTS = {
    "Q": (20.0, 45.0, 5.0, 5.0, 4.0, 5.0, 20.0, 4.0),
    "R": (1.0, 2.0),
    "QT": (15.0, 30.0, 2.0, 2.0, 4.0, 4.0, 8.0, 2.0),
}
GUESSES = ("hover", "quasistatic")
ARMIJO_PRESETS = ("conventional", "report")


@dataclasses.dataclass(frozen=True)
class Task:
    """One optimal-control problem of the report, and how to solve it.

    reference: step | smooth | doubles. duration [s] and dt [s]: TT = round(duration/dt).
    start, end: (xp, yp) of the two hovering equilibria [m]. Q [8], R [2], QT [8]: the
    diagonal weights. velocity: report | consistent (``quadmj.reference``). guess: hover |
    quasistatic. newton: ``NewtonOptions``. params: ``Params`` of the model. tracking:
    ``quadmj.tracking.TrackingConfig``, the tracking controllers' own weights.
    """

    name: str
    reference: str
    duration: float
    dt: float = 0.01
    start: tuple[float, float] = (0.0, 0.0)
    end: tuple[float, float] = (2.0, 1.0)
    Q: tuple[float, ...] = SMOOTH_WEIGHTS["Q"]
    R: tuple[float, ...] = SMOOTH_WEIGHTS["R"]
    QT: tuple[float, ...] = SMOOTH_WEIGHTS["QT"]
    velocity: str = "report"
    guess: str = "hover"
    newton: NewtonOptions = dataclasses.field(default_factory=NewtonOptions)
    params: Params = dataclasses.field(default_factory=Params)
    tracking: TrackingConfig = dataclasses.field(default_factory=TrackingConfig)

    def __post_init__(self) -> None:
        if self.reference not in REFERENCE_KINDS:
            raise InputError(f"reference must be one of {REFERENCE_KINDS}, got {self.reference!r}")
        if self.velocity not in VELOCITY_MODES:
            raise InputError(f"velocity must be one of {VELOCITY_MODES}, got {self.velocity!r}")
        if self.guess not in GUESSES:
            raise InputError(f"guess must be one of {GUESSES}, got {self.guess!r}")
        check_dt(self.dt)
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise InputError(
                f"duration must be a positive number of seconds, got {self.duration!r}"
            )
        if self.TT < 6:
            raise InputError(
                f"duration / dt gives only {self.TT} samples (duration={self.duration}, "
                f"dt={self.dt}); at least 6 are needed"
            )
        for name in ("start", "end"):
            object.__setattr__(self, name, float_tuple(getattr(self, name), name, 2))
        for name, size in (("Q", NX), ("R", NU), ("QT", NX)):
            value = diagonal_weights(getattr(self, name), name, size, positive=name == "R")
            object.__setattr__(self, name, value)

    @property
    def TT(self) -> int:
        """Number of samples (states) of the horizon."""
        return round(self.duration / self.dt)

    def override(self, overrides: Mapping[str, Any] | None) -> Task:
        """A copy with ``key -> value`` changes; values may be strings (as from a CLI)."""
        return _apply(self, dict(overrides or {}))

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["TT"] = self.TT
        return out

    def problem(self) -> Problem:
        """The discretized problem: reference, cost, model, x0 and the initial guess."""
        x_eq0, u_eq0 = hover(*self.start, params=self.params)
        x_eq1, u_eq1 = hover(*self.end, params=self.params)
        ref = build_reference(
            self.reference,
            x_eq0,
            u_eq0,
            x_eq1,
            u_eq1,
            TT=self.TT,
            dt=self.dt,
            velocity=self.velocity,
        )
        cost = TrackingCost(np.diag(self.Q), np.diag(self.R), np.diag(self.QT), ref.x, ref.u)
        model = EulerQuadrotor(self.params, dt=self.dt)
        x0 = ref.x[0].copy()
        if self.guess == "hover":
            U0 = np.tile(u_eq0, (self.TT - 1, 1))
        else:
            _, U0 = quasi_static_guess(model, ref.x, ref.u, x0, Q=cost.Q, R=cost.R)
        return Problem(self, ref, cost, model, x0, U0)


@dataclasses.dataclass(frozen=True)
class Problem:
    """A task made concrete. x0: [8]; U0: [TT-1, 2] the initial guess's inputs."""

    task: Task
    reference: Reference
    cost: TrackingCost
    model: EulerQuadrotor
    x0: np.ndarray
    U0: np.ndarray


TASKS: dict[str, Task] = {
    "1": Task(name="1", reference="step", duration=10.0, **STEP_WEIGHTS),
    "2": Task(name="2", reference="smooth", duration=30.0, **SMOOTH_WEIGHTS),
    "doubles": Task(name="doubles", reference="doubles", duration=30.0, **SMOOTH_WEIGHTS),
}


def task_names() -> tuple[str, ...]:
    return tuple(TASKS)


def get_task(name: str, overrides: Mapping[str, Any] | None = None) -> Task:
    """The registered task ``name`` with ``overrides`` applied."""
    key = str(name).lower()
    if key in ("step", "task1"):
        key = "1"
    if key in ("smooth", "task2"):
        key = "2"
    if key not in TASKS:
        raise InputError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[key].override(overrides)


def load_overrides(path: str | os.PathLike) -> dict[str, Any]:
    """Read overrides from a TOML file: top-level keys, and tables [newton] and [params].

    The file is validated (``quadmj.files.load_toml``): missing, binary or malformed, it is
    an InputError naming it.
    """
    from quadmj.files import load_toml

    data = load_toml(path, "a TOML file of task settings (top-level keys, [newton], [params])")
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                flat[f"{key}.{sub}"] = v
        else:
            flat[key] = value
    return flat


# -- overrides -----------------------------------------------------------------------------


def _convert(value: Any, like: Any, key: str) -> Any:
    """Convert ``value`` (often a string) to the type of the current value ``like``."""
    try:
        if like is None:  # an optional number (e.g. params.F_max): "none" keeps the default
            return None if str(value).strip().lower() in ("none", "") else float(value)
        if isinstance(like, bool):
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                return value.lower() in ("true", "1", "yes")
            return bool(value)
        if isinstance(like, int):
            return int(value)
        if isinstance(like, float):
            return float(value)
        if isinstance(like, tuple):
            if isinstance(value, str):
                parts = [p for p in value.replace(";", ",").split(",") if p.strip()]
                return tuple(type(like[0])(p) if like else float(p) for p in parts)
            return tuple(value)
        if isinstance(like, str):
            return str(value)
    except (TypeError, ValueError):
        kind = type(like).__name__ if not isinstance(like, tuple) else "comma-separated numbers"
        raise InputError(f"{key} expects {kind}, got {value!r}") from None
    return value


def _apply(obj, overrides: dict[str, Any]):
    changes: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    names = {f.name for f in dataclasses.fields(obj)}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        if head == "armijo" and isinstance(obj, Task) and not rest:
            if value not in ARMIJO_PRESETS:
                raise InputError(f"armijo must be one of {ARMIJO_PRESETS}, got {value!r}")
            c = 0.5 if value == "report" else NewtonOptions().armijo_c
            nested.setdefault("newton", {})["armijo_c"] = c
            continue
        if head not in names or head == "name":
            valid = sorted(names - {"name"}) + (["armijo"] if isinstance(obj, Task) else [])
            raise InputError(f"unknown setting {key!r}; valid: {', '.join(valid)}")
        current = getattr(obj, head)
        if rest:
            if not dataclasses.is_dataclass(current):
                raise InputError(f"{head} has no sub-settings (got {key!r})")
            nested.setdefault(head, {})[rest] = value
        elif dataclasses.is_dataclass(current):
            raise InputError(f"{head} is a group of settings: use {head}.<name>=value")
        elif head == "store_iterates":
            text = ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)
            try:
                changes[head] = (
                    "all" if text == "all" else tuple(int(v) for v in text.split(",") if v.strip())
                )
            except ValueError:
                raise InputError(
                    f"{key} expects 'all' or iteration numbers, got {value!r}"
                ) from None
        else:
            changes[head] = _convert(value, current, key)
    for head, sub in nested.items():
        changes[head] = _apply(getattr(obj, head), sub)
    return dataclasses.replace(obj, **changes) if changes else obj
