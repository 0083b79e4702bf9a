"""Physical variants of the MuJoCo twin, for model-mismatch studies.

The controllers are designed on the analytic model with Table 1's parameters; a
``Mismatch`` describes how the *plant* differs, and ``make_variant`` applies it to the MJCF
through ``mujoco.MjSpec`` (no XML string editing):

  load_mass, link_length, drone_mass, drone_inertia, rotor_arm   scale factors (1 = nominal)
  air_density [kg/m^3]   aerodynamic drag through MuJoCo's ellipsoid fluid model on every
                         geom of the drone and the load (1.204 is air at 20 C; 0 = vacuum)
  wind [m/s]             steady horizontal air speed along world x (acts through the drag)
  gust [m/s], gust_period [s], seed
                         a gusty component added to ``wind`` over time; the MuJoCo plant
                         writes ``Mismatch.wind_at(t)`` into ``model.opt.wind`` each step
  actuator_lag [s]       first-order rotor lag: thrust follows ctrl with this time constant

Wind needs air: a non-zero ``wind`` or ``gust`` with ``air_density = 0`` is refused.
"""

from __future__ import annotations

import dataclasses
import math
import os

import mujoco
import numpy as np

from quadmj.errors import InputError
from quadmj.io import parse_pairs
from quadmj.twin import DEFAULT_ACTUATORS, DEFAULT_JOINTS, load_spec

__all__ = ["AIR_DENSITY", "Mismatch", "make_variant"]

AIR_DENSITY = 1.204  # kg/m^3, dry air at 20 C
_SCALES = ("load_mass", "link_length", "drone_mass", "drone_inertia", "rotor_arm")


@dataclasses.dataclass(frozen=True)
class Mismatch:
    """How the simulated plant differs from the design model (see the module docstring)."""

    load_mass: float = 1.0
    link_length: float = 1.0
    drone_mass: float = 1.0
    drone_inertia: float = 1.0
    rotor_arm: float = 1.0
    air_density: float = 0.0
    wind: float = 0.0
    gust: float = 0.0
    gust_period: float = 3.0
    actuator_lag: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "seed":
                if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                    raise InputError(f"Mismatch.seed must be an integer, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise InputError(f"Mismatch.{field.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise InputError(f"Mismatch.{field.name} must be finite, got {value!r}")
            object.__setattr__(self, field.name, float(value))
        for name in _SCALES:
            if getattr(self, name) <= 0:
                raise InputError(
                    f"Mismatch.{name} is a scale factor and must be positive, got "
                    f"{getattr(self, name)!r}"
                )
        for name in ("air_density", "gust", "actuator_lag"):
            if getattr(self, name) < 0:
                raise InputError(f"Mismatch.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.gust_period <= 0:
            raise InputError(f"Mismatch.gust_period must be positive, got {self.gust_period!r}")
        if (self.wind != 0 or self.gust != 0) and self.air_density == 0:
            raise InputError(
                "wind and gusts act through aerodynamic drag: set air_density > 0 "
                f"(air is {AIR_DENSITY} kg/m^3) together with wind={self.wind}, gust={self.gust}"
            )

    @property
    def is_nominal(self) -> bool:
        return self == Mismatch(seed=self.seed)

    @property
    def is_gusty(self) -> bool:
        return self.gust > 0

    def replace(self, **changes) -> Mismatch:
        return dataclasses.replace(self, **changes)

    def wind_at(self, t: float) -> np.ndarray:
        """Air velocity [3] (world frame, m/s) at time t [s]: steady wind plus gusts.

        The gust is a sum of three sinusoids (periods gust_period, /2.3, /5.1) with phases
        drawn from ``seed``, scaled so that its peak never exceeds ``gust``.
        """
        speed = self.wind
        if self.gust > 0:
            phases = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, 3)
            periods = self.gust_period / np.array([1.0, 2.3, 5.1])
            weights = np.array([0.6, 0.3, 0.1])
            speed += self.gust * float(np.sum(weights * np.sin(2 * np.pi * t / periods + phases)))
        return np.array([speed, 0.0, 0.0])

    @classmethod
    def parse(cls, text: str | None) -> Mismatch:
        """``"load_mass=1.3, wind=2, air_density=1.204"`` -> Mismatch (the CLI's syntax)."""
        fields: dict = {}
        for key, value in parse_pairs(text or "", "mismatch").items():
            if key not in cls.__dataclass_fields__:
                raise InputError(
                    f"unknown mismatch {key!r}; valid: {', '.join(cls.__dataclass_fields__)}"
                )
            try:
                fields[key] = int(value) if key == "seed" else float(value)
            except ValueError:
                raise InputError(f"mismatch {key} must be a number, got {value!r}") from None
        return cls(**fields)

    def describe(self) -> str:
        """The non-nominal fields, e.g. ``'load_mass=1.3, link_length=1.2'`` (or 'nominal')."""
        default = Mismatch()
        parts = [
            f"{f.name}={getattr(self, f.name):g}"
            for f in dataclasses.fields(self)
            if f.name != "seed" and getattr(self, f.name) != getattr(default, f.name)
        ]
        return ", ".join(parts) or "nominal"


def _scale_x(vec, factor: float) -> None:
    vec[0] *= factor


def make_variant(
    mismatch: Mismatch | None = None,
    *,
    path: str | os.PathLike | None = None,
    joints: dict[str, str] | None = None,
    actuators: tuple[str, str] = DEFAULT_ACTUATORS,
) -> mujoco.MjModel:
    """Compile the twin (``path``, default the shipped one) with ``mismatch`` applied.

    The drone body is the body of the theta joint and the load body that of the alpha
    joint; the rotors are the actuators' sites. Returns a new ``mujoco.MjModel``.
    """
    mismatch = mismatch or Mismatch()
    joints = dict(DEFAULT_JOINTS if joints is None else joints)
    spec = load_spec(path)
    try:
        drone = spec.joint(joints["theta"]).parent
        load = spec.joint(joints["alpha"]).parent
        sites = [spec.site(spec.actuator(a).target) for a in actuators]
    except (AttributeError, KeyError, ValueError, TypeError) as exc:
        raise InputError(
            f"the model lacks the joints {joints} or actuators {actuators} a variant edits: {exc}"
        ) from None
    if drone is None or load is None or any(s is None for s in sites):
        raise InputError(
            f"the model lacks the joints {sorted(joints.values())} or the actuators "
            f"{list(actuators)} (with sites) that a variant edits"
        )
    load.mass *= mismatch.load_mass
    drone.mass *= mismatch.drone_mass
    drone.inertia = np.asarray(drone.inertia) * mismatch.drone_inertia
    if mismatch.link_length != 1.0:
        k = mismatch.link_length
        load.ipos = np.asarray(load.ipos) * k
        for geom in load.geoms:
            geom.pos = np.asarray(geom.pos) * k
            geom.fromto = np.asarray(geom.fromto) * k
        for site in load.sites:
            site.pos = np.asarray(site.pos) * k
        for camera in drone.cameras:  # close-ups of drone and load keep the load in view
            camera.fovy = float(min(camera.fovy * max(k, 1.0), 120.0))
    if mismatch.rotor_arm != 1.0:
        k = mismatch.rotor_arm
        for site in sites:
            site.pos = np.asarray(site.pos) * [k, 1.0, 1.0]
        for geom in drone.geoms:  # rotor and motor visuals follow their sites
            pos = np.asarray(geom.pos, dtype=float)
            if abs(pos[0]) > 1e-9:
                geom.pos = pos * [k, 1.0, 1.0]
            fromto = np.asarray(geom.fromto, dtype=float)
            if np.any(fromto != 0):
                geom.fromto = fromto * [k, 1, 1, k, 1, 1]
    if mismatch.air_density > 0:
        spec.option.density = mismatch.air_density
        spec.option.wind = mismatch.wind_at(0.0)
        for body in (drone, load):
            for geom in body.geoms:
                geom.fluid_ellipsoid = 1.0
    if mismatch.actuator_lag > 0:
        for name in actuators:
            act = spec.actuator(name)
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            act.dynprm = np.r_[mismatch.actuator_lag, np.zeros(len(act.dynprm) - 1)]
    try:
        return spec.compile()
    except ValueError as exc:
        raise InputError(f"the variant ({mismatch.describe()}) does not compile: {exc}") from None
