"""The search space of ``quadmj tune``: which tracking weights vary, over which ranges.

A parameter is one entry of ``quadmj.tracking.TrackingConfig`` (or a group of entries that
move together), sampled by Optuna on a log scale unless ``log = false``:

  Q.<state>      one diagonal entry of the tracking Q [8]: Q.xp, Q.yp, Q.alpha, Q.theta,
                 Q.vx, Q.vy, Q.w_alpha, Q.w_theta (``quadmj.model.STATE_NAMES``)
  R.Fs, R.Fd     the input weights [2]
  Qi.x, Qi.y     the weights on the integral of the position error [2]; ``Qi`` both
  horizon        the MPC horizon [steps] (an integer)
  terminal_scale the MPC's terminal weight over the LQR cost-to-go

Entries not in the space keep the starting weights (the task's ``tracking``, as changed
by ``--set tracking.*`` / ``--config``). ``R.Fs`` is not in the default space: the LQR
gain is invariant to scaling Q, R and Qi together, so one weight fixes the scale.

Default space (``default_space(controller)``), wide log ranges about the robust
defaults (``TrackingConfig``; the report's weights lie inside them too):

  Q.xp, Q.yp            10 .. 1e5        Q.alpha, Q.theta      0.1 .. 1e3
  Q.vx, Q.vy            0.1 .. 1e3       Q.w_alpha, Q.w_theta  0.1 .. 1e3
  R.Fd                  0.1 .. 1e3       Qi                    10 .. 1e6
  terminal_scale (MPC)  0.3 .. 10

A spec replaces it (TOML ``[space]`` table, ``--space FILE.toml``) or changes single
parameters (``--param NAME=LO:HI``, ``NAME=LO:HI:lin`` for a linear scale)::

  [space]
  "Q.xp" = "100:1e5"                 # or {lo = 100, hi = 1e5, log = true}
  Qi = {lo = 1e3, hi = 1e6}
  [space.Q]                          # nested tables are the same names
  theta = "1:1e3"
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

from quadmj.errors import InputError

__all__ = [
    "PARAMETERS",
    "Param",
    "SearchSpace",
    "default_space",
    "load_space_file",
    "parse_param",
]


def _targets() -> dict[str, tuple[tuple[str, int], ...]]:
    from quadmj.model import STATE_NAMES

    out: dict[str, tuple[tuple[str, int], ...]] = {
        f"Q.{s}": (("Q", i),) for i, s in enumerate(STATE_NAMES)
    }
    out.update({"R.Fs": (("R", 0),), "R.Fd": (("R", 1),)})
    out.update({"Qi.x": (("Qi", 0),), "Qi.y": (("Qi", 1),), "Qi": (("Qi", 0), ("Qi", 1))})
    out.update({"horizon": (("horizon", 0),), "terminal_scale": (("terminal_scale", 0),)})
    return out


#: name -> the (TrackingConfig field, index) entries it sets.
PARAMETERS: dict[str, tuple[tuple[str, int], ...]] = _targets()


@dataclasses.dataclass(frozen=True)
class Param:
    """One searched parameter: ``name`` (see ``PARAMETERS``), range [lo, hi], log scale."""

    name: str
    lo: float
    hi: float
    log: bool = True

    def __post_init__(self) -> None:
        if self.name not in PARAMETERS:
            raise InputError(
                f"unknown tuning parameter {self.name!r}; valid: {', '.join(PARAMETERS)}"
            )
        for end in ("lo", "hi"):
            v = getattr(self, end)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"parameter {self.name}: {end} must be a finite number, got {v!r}")
            object.__setattr__(self, end, float(v))
        if not isinstance(self.log, bool):
            raise InputError(f"parameter {self.name}: log must be true or false, got {self.log!r}")
        if self.lo >= self.hi:
            raise InputError(f"parameter {self.name}: needs LO < HI, got {self.lo:g}:{self.hi:g}")
        floor = 1.0 if self.integer else 0.0
        if (
            self.lo < floor
            or (self.log and self.lo <= 0)
            or (self.name.startswith("R") and self.lo <= 0)
        ):
            raise InputError(
                f"parameter {self.name}: LO must be > 0 (weights, log scale) and >= {floor:g}, "
                f"got {self.lo:g}"
            )
        if self.integer and (self.lo != int(self.lo) or self.hi != int(self.hi)):
            raise InputError(f"parameter {self.name} takes integers, got {self.lo:g}:{self.hi:g}")

    @property
    def integer(self) -> bool:
        return self.name == "horizon"

    def suggest(self, trial) -> float:
        """The trial's value (Optuna ``suggest_float`` / ``suggest_int``)."""
        if self.integer:
            return trial.suggest_int(self.name, int(self.lo), int(self.hi), log=self.log)
        return trial.suggest_float(self.name, self.lo, self.hi, log=self.log)

    def clip(self, value: float) -> float:
        v = min(max(float(value), self.lo), self.hi)
        return round(v) if self.integer else v

    def describe(self) -> str:
        return f"{self.name}={self.lo:g}:{self.hi:g}" + ("" if self.log else ":lin")

    def to_dict(self) -> dict:
        return {"name": self.name, "lo": self.lo, "hi": self.hi, "log": self.log}


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """The searched parameters (each name once, no two setting the same entry)."""

    params: tuple[Param, ...]

    def __post_init__(self) -> None:
        params = tuple(self.params)
        if not params:
            raise InputError("the search space is empty: give at least one parameter")
        seen: dict[tuple[str, int], str] = {}
        for p in params:
            for target in PARAMETERS[p.name]:
                if target in seen:
                    raise InputError(
                        f"parameters {seen[target]} and {p.name} set the same weight; keep one"
                    )
                seen[target] = p.name
        object.__setattr__(self, "params", params)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def check_controller(self, controller: str) -> None:
        mpc_only = [p.name for p in self.params if p.name in ("horizon", "terminal_scale")]
        if controller != "mpc" and mpc_only:
            raise InputError(f"{', '.join(mpc_only)} tune the MPC only (--controller mpc)")

    def with_params(self, extra: Sequence[Param]) -> SearchSpace:
        """This space with ``extra`` added or replacing the parameters of the same name."""
        names = {p.name for p in extra}
        return SearchSpace(tuple(p for p in self.params if p.name not in names) + tuple(extra))

    def values_of(self, config) -> dict[str, float]:
        """The parameters' values in a ``TrackingConfig`` with concrete vectors, clipped
        into the ranges (the starting point enqueued as the study's first trial)."""
        out = {}
        for p in self.params:
            field, i = PARAMETERS[p.name][0]
            v = getattr(config, field)
            out[p.name] = p.clip(v[i] if isinstance(v, tuple) else v)
        return out

    def apply(self, config, values: Mapping[str, float]):
        """``config`` (a ``TrackingConfig`` with concrete vectors) with ``values`` set."""
        changes: dict[str, Any] = {}
        for name, value in values.items():
            for field, i in PARAMETERS[name]:
                current = changes.get(field, getattr(config, field))
                if isinstance(current, tuple):
                    current = list(current)
                    current[i] = float(value)
                    changes[field] = tuple(current)
                else:
                    changes[field] = int(value) if field == "horizon" else float(value)
        return dataclasses.replace(config, **changes)

    def to_dict(self) -> list[dict]:
        return [p.to_dict() for p in self.params]

    def describe(self) -> str:
        return " ".join(p.describe() for p in self.params)


_DEFAULT = (
    ("Q.xp", 10.0, 1e5), ("Q.yp", 10.0, 1e5), ("Q.alpha", 0.1, 1e3), ("Q.theta", 0.1, 1e3),
    ("Q.vx", 0.1, 1e3), ("Q.vy", 0.1, 1e3), ("Q.w_alpha", 0.1, 1e3), ("Q.w_theta", 0.1, 1e3),
    ("R.Fd", 0.1, 1e3), ("Qi", 10.0, 1e6),
)  # fmt: skip


def default_space(controller: str = "lqr") -> SearchSpace:
    """The documented default space (module docstring) for ``controller``."""
    params = [Param(n, lo, hi) for n, lo, hi in _DEFAULT]
    if controller == "mpc":
        params.append(Param("terminal_scale", 0.3, 10.0))
    return SearchSpace(tuple(params))


def _number(text: Any, what: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {text!r}") from None
    return v


def parse_param(text: str | None = None, *, name: str | None = None, value: Any = None) -> Param:
    """``"Q.xp=10:1e5"`` (``:lin`` for a linear scale), or a TOML name and value
    ("LO:HI[:lin]", {lo, hi, log}) -> Param."""
    if text is not None:
        name, sep, value = text.partition("=")
        if not sep or not name.strip():
            raise InputError(f"--param expects NAME=LO:HI, got {text!r}")
        name = name.strip()
    assert name is not None
    if name not in PARAMETERS:
        raise InputError(f"unknown tuning parameter {name!r}; valid: {', '.join(PARAMETERS)}")
    if isinstance(value, Mapping):
        unknown = set(value) - {"lo", "hi", "log"}
        if unknown or not {"lo", "hi"} <= set(value):
            raise InputError(f"parameter {name}: a table needs lo, hi (and log), got {dict(value)}")
        log = value.get("log", True)
        return Param(name, _number(value["lo"], f"{name} lo"), _number(value["hi"], f"{name} hi"),
                     log=log)  # fmt: skip
    if not isinstance(value, str) or value.count(":") not in (1, 2):
        raise InputError(f"parameter {name} needs LO:HI or LO:HI:lin, got {value!r}")
    parts = value.strip().split(":")
    log = True
    if len(parts) == 3:
        if parts[2].strip() not in ("lin", "log"):
            raise InputError(f"parameter {name}: the scale must be lin or log, got {parts[2]!r}")
        log = parts[2].strip() == "log"
    return Param(name, _number(parts[0], f"{name} LO"), _number(parts[1], f"{name} HI"), log=log)


def space_from_mapping(table: Mapping[str, Any], *, where: str = "space") -> SearchSpace:
    """A ``[space]`` table (nested tables are dotted names) -> SearchSpace."""
    if not isinstance(table, Mapping):
        raise InputError(f'{where}: [space] must be a table of NAME = "LO:HI"')
    params = []

    def walk(prefix: str, t: Mapping) -> None:
        for k, v in t.items():
            name = f"{prefix}{k}"
            if isinstance(v, Mapping) and name not in PARAMETERS:
                walk(f"{name}.", v)
            else:
                try:
                    params.append(parse_param(name=name, value=v))
                except InputError as exc:
                    raise InputError(f"{where}: {exc}") from None

    walk("", table)
    return SearchSpace(tuple(params))


def load_space_file(path: str) -> SearchSpace:
    """Read the ``[space]`` table of a TOML file (InputError if missing or bad)."""
    from quadmj.files import load_toml

    p = pathlib.Path(path)
    data = load_toml(p, "a search space (TOML with one [space] table)")
    unknown = sorted(set(data) - {"space"})
    if "space" not in data or unknown:
        raise InputError(f"{p}: expected one [space] table, got keys {sorted(data)}")
    return space_from_mapping(data["space"], where=str(p))
