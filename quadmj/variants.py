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
  rotor_max              scale factor of each rotor's thrust limit (the actuators'
                         ``ctrlrange``, which MuJoCo clamps)

``make_variant(mismatch, params=...)`` first sets the shipped twin to ``params`` (masses,
inertia, link, arm, rotor limit F_max), then applies the mismatch on top: the plant is the
design model's system, changed by the mismatch. ``rotor_limits=False`` gives the report's
unlimited rotors (any thrust, even negative).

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
#: RK4's stability interval on the negative real axis: a first-order lag with time
#: constant tau is integrated stably only for timestep / tau <= 2.785.
_RK4_REAL_AXIS = 2.785
_SCALES = ("load_mass", "link_length", "drone_mass", "drone_inertia", "rotor_arm", "rotor_max")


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
    rotor_max: float = 1.0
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


def _file_quantities(drone, load, sites) -> dict[str, float]:
    """The MJCF's own M, m, J, L, l (spec values of the drone and load bodies)."""
    return {
        "M": float(drone.mass),
        "m": float(load.mass),
        "J": float(np.asarray(drone.inertia)[1]),
        "L": float(np.linalg.norm(load.ipos)),
        "l": float(np.mean([abs(np.asarray(site.pos)[0]) for site in sites])),
    }


def make_variant(
    mismatch: Mismatch | None = None,
    *,
    path: str | os.PathLike | None = None,
    params=None,
    rotor_limits: bool = True,
    joints: dict[str, str] | None = None,
    actuators: tuple[str, str] = DEFAULT_ACTUATORS,
) -> mujoco.MjModel:
    """Compile the twin (``path``, default the shipped one) with ``mismatch`` applied.

    ``params`` (a ``quadmj.Params``): set the model's masses, inertia, link length, rotor
    arm and rotor limit to these values first (the mismatch then scales them). Without it
    the file's own values are scaled. ``rotor_limits``: each rotor's thrust is limited to
    [0, F_max] by the actuators' ``ctrlrange`` (F_max from ``params``, else the file's
    range, else Table 1's (M + m) g), times ``mismatch.rotor_max``; False removes the limits.

    The drone body is the body of the theta joint and the load body that of the alpha
    joint; the rotors are the actuators' sites. Returns a new ``mujoco.MjModel``.
    """
    from quadmj.params import Params

    mismatch = mismatch or Mismatch()
    joints = dict(DEFAULT_JOINTS if joints is None else joints)
    spec = load_spec(path)
    try:
        drone = spec.joint(joints["theta"]).parent
        load = spec.joint(joints["alpha"]).parent
        acts = [spec.actuator(a) for a in actuators]
        sites = [spec.site(a.target) for a in acts]
    except (AttributeError, KeyError, ValueError, TypeError) as exc:
        raise InputError(
            f"the model lacks the joints {joints} or actuators {actuators} a variant edits: {exc}"
        ) from None
    if drone is None or load is None or any(s is None for s in sites):
        raise InputError(
            f"the model lacks the joints {sorted(joints.values())} or the actuators "
            f"{list(actuators)} (with sites) that a variant edits"
        )
    scale = {name: getattr(mismatch, name) for name in _SCALES}
    if params is not None:
        have = _file_quantities(drone, load, sites)
        for name, key in (
            ("drone_mass", "M"),
            ("load_mass", "m"),
            ("drone_inertia", "J"),
            ("link_length", "L"),
            ("rotor_arm", "l"),
        ):
            scale[name] *= getattr(params, key) / have[key]
    load.mass *= scale["load_mass"]
    drone.mass *= scale["drone_mass"]
    drone.inertia = np.asarray(drone.inertia) * scale["drone_inertia"]
    if scale["link_length"] != 1.0:
        k = scale["link_length"]
        load.ipos = np.asarray(load.ipos) * k
        for geom in load.geoms:
            geom.pos = np.asarray(geom.pos) * k
            geom.fromto = np.asarray(geom.fromto) * k
        for site in load.sites:
            site.pos = np.asarray(site.pos) * k
        for camera in drone.cameras:  # close-ups of drone and load keep the load in view
            camera.fovy = float(min(camera.fovy * max(k, 1.0), 120.0))
    if scale["rotor_arm"] != 1.0:
        k = scale["rotor_arm"]
        for site in sites:
            site.pos = np.asarray(site.pos) * [k, 1.0, 1.0]
        for geom in drone.geoms:  # rotor and motor visuals follow their sites
            pos = np.asarray(geom.pos, dtype=float)
            if abs(pos[0]) > 1e-9:
                geom.pos = pos * [k, 1.0, 1.0]
            fromto = np.asarray(geom.fromto, dtype=float)
            if np.any(fromto != 0):
                geom.fromto = fromto * [k, 1, 1, k, 1, 1]
    for act in acts:
        gain = float(np.asarray(act.gear)[2])
        if not rotor_limits:
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            continue
        if params is not None:
            f_max = params.rotor_max
        elif act.ctrllimited == mujoco.mjtLimited.mjLIMITED_TRUE or (
            act.ctrllimited == mujoco.mjtLimited.mjLIMITED_AUTO
            and np.asarray(act.ctrlrange)[1] > np.asarray(act.ctrlrange)[0]
        ):
            f_max = float(np.asarray(act.ctrlrange)[1]) * gain
        else:
            f_max = Params().rotor_max
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = np.array([0.0, f_max * scale["rotor_max"] / gain])
    if mismatch.air_density > 0:
        spec.option.density = mismatch.air_density
        spec.option.wind = mismatch.wind_at(0.0)
        for body in (drone, load):
            for geom in body.geoms:
                geom.fluid_ellipsoid = 1.0
    if mismatch.actuator_lag > 0:
        h = float(spec.option.timestep)
        if spec.option.integrator == mujoco.mjtIntegrator.mjINT_RK4 and (
            mismatch.actuator_lag < h / _RK4_REAL_AXIS
        ):
            raise InputError(
                f"actuator_lag={mismatch.actuator_lag:g} s is below what RK4 at the model's "
                f"timestep {h:g} s integrates stably ({h / _RK4_REAL_AXIS:.2g} s = timestep / "
                f"{_RK4_REAL_AXIS}): use 0 (no lag) or at least that"
            )
        for act in acts:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            act.dynprm = np.r_[mismatch.actuator_lag, np.zeros(len(act.dynprm) - 1)]
    try:
        return spec.compile()
    except ValueError as exc:
        raise InputError(f"the variant ({mismatch.describe()}) does not compile: {exc}") from None
