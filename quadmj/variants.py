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

import copy
import dataclasses
import math
import os
import threading

import mujoco
import numpy as np

from quadmj.errors import InputError
from quadmj.io import parse_pairs
from quadmj.twin import DEFAULT_ACTUATORS, DEFAULT_JOINTS, load_spec

__all__ = [
    "AIR_DENSITY",
    "Mismatch",
    "check_lag",
    "make_variant",
    "renumber_variant",
    "variant_key",
]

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
    reuse: bool = True,
) -> mujoco.MjModel:
    """Compile the twin (``path``, default the shipped one) with ``mismatch`` applied.

    ``params`` (a ``quadmj.Params``): set the model's masses, inertia, link length, rotor
    arm and rotor limit to these values first (the mismatch then scales them). Without it
    the file's own values are scaled. ``rotor_limits``: each rotor's thrust is limited to
    [0, F_max] by the actuators' ``ctrlrange`` (F_max from ``params``, else the file's
    range, else Table 1's (M + m) g), times ``mismatch.rotor_max``; False removes the limits.

    The drone body is the body of the theta joint and the load body that of the alpha
    joint; the rotors are the actuators' sites. Returns a new ``mujoco.MjModel``.

    ``reuse``: a variant that differs from one compiled before (in this process) only in
    numbers that MuJoCo's compiler copies as they are (load_mass, drone_mass,
    drone_inertia, rotor_max, actuator_lag when both lag, air_density and wind when both
    have air) is a copy of that compiled model with those numbers set and the derived
    constants recomputed (``mujoco.mj_setConst``): the same model as compiling it
    (tested field by field), ~1 ms instead of ~7 ms (``renumber_variant`` on a model of
    one's own: ~0.3 ms). The geometry (link_length, rotor_arm), the file, the
    params and the limits select the compiled base. False: always compile.
    """
    mismatch = mismatch or Mismatch()
    joints = dict(DEFAULT_JOINTS if joints is None else joints)
    key = _base_key(mismatch, path, params, rotor_limits, joints, actuators) if reuse else None
    base = _BASES.get(key) if key is not None else None
    if base is None:
        spec, parts = _variant_spec(mismatch, path, params, rotor_limits, joints, actuators)
        try:
            model = spec.compile()
        except ValueError as exc:
            raise InputError(
                f"the variant ({mismatch.describe()}) does not compile: {exc}"
            ) from None
        if key is not None:
            parts["ids"] = {
                "drone": int(model.jnt_bodyid[model.joint(joints["theta"]).id]),
                "load": int(model.jnt_bodyid[model.joint(joints["alpha"]).id]),
                "actuators": [model.actuator(a).id for a in actuators],
            }
            if len(_BASES) >= _MAX_BASES:
                _BASES.pop(next(iter(_BASES)))
            _BASES[key] = (copy.copy(model), parts, mujoco.MjData(model))
        return model
    model = copy.copy(base[0])
    _renumber(model, base, mismatch, params, rotor_limits)
    return model


def variant_key(mismatch: Mismatch | None = None, *, path=None, params=None,
                rotor_limits: bool = True):  # fmt: skip
    """The structure of a variant (hashable) of ``make_variant``'s arguments (the default
    joints and actuators): two variants with the same key differ only in the numbers
    ``make_variant(reuse=True)`` sets on a copy of one compiled base. None for a file that
    cannot be read."""
    joints = dict(DEFAULT_JOINTS)
    return _base_key(mismatch or Mismatch(), path, params, rotor_limits, joints, DEFAULT_ACTUATORS)


def renumber_variant(model: mujoco.MjModel, key, mismatch: Mismatch, *, params=None,
                     rotor_limits: bool = True) -> bool:  # fmt: skip
    """Set ``model``, a variant of structure ``key`` (``variant_key``) built by
    ``make_variant``, to ``mismatch`` in place: the model ``make_variant`` would return.
    False (nothing changed) when that structure's compiled base is no longer cached."""
    base = _BASES.get(key) if key is not None else None
    if base is None:
        return False
    _renumber(model, base, mismatch, params, rotor_limits)
    return True


def _renumber(model, base, mismatch, params, rotor_limits) -> None:
    """Write the numbers of ``mismatch`` (``_numbers``) into ``model`` (of ``base``'s
    structure) and recompute its derived constants."""
    compiled = base[0]
    check_lag(mismatch, compiled.opt.timestep, compiled.opt.integrator)
    with _SCRATCH_LOCK:  # the base's scratch MjData serves one thread at a time
        _renumber_into(model, base, mismatch, params, rotor_limits)


def _renumber_into(model, base, mismatch, params, rotor_limits) -> None:
    compiled, parts, data = base  # data: scratch for mj_setConst (same sizes)
    nums = _numbers(parts, mismatch, params, rotor_limits)
    ids = parts["ids"]
    model.body_mass[ids["drone"]] = nums["drone_mass"]
    model.body_mass[ids["load"]] = nums["load_mass"]
    model.body_inertia[ids["drone"]] = nums["drone_inertia"]
    for a, rng in zip(ids["actuators"], nums["ctrlrange"]):
        if rng is not None:
            model.actuator_ctrlrange[a] = rng
        if mismatch.actuator_lag > 0:
            model.actuator_dynprm[a, 0] = mismatch.actuator_lag
    model.opt.density = compiled.opt.density
    model.opt.wind = compiled.opt.wind  # a gusty plant writes its wind here as it runs
    if mismatch.air_density > 0:
        model.opt.density = mismatch.air_density
        model.opt.wind = mismatch.wind_at(0.0)
    mujoco.mj_setConst(model, data)
    # the compiler's statistics that mj_setConst leaves (they scale the viewer's
    # perturbations, not the physics): the mean body mass and the mean diagonal of M(qpos0)
    model.stat.meanmass = _mean(model.body_mass[1:])
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    model.stat.meaninertia = _mean(np.diag(full))


def _mean(values) -> float:
    """Sum in order, then divide (as MuJoCo's compiler does)."""
    total = 0.0
    for v in values:
        total += float(v)
    return total / len(values)


#: Compiled bases of ``make_variant(reuse=True)``: structure key -> (model, parts, a
#: scratch MjData), the oldest dropped beyond _MAX_BASES.
_BASES: dict = {}
_MAX_BASES = 8
_SCRATCH_LOCK = threading.Lock()


def _base_key(mismatch, path, params, rotor_limits, joints, actuators):
    """What selects a compiled base: the file (and its version), params, rotor limits,
    names, the geometry scales, and whether there is air and rotor lag."""
    if path is None:
        where = None
    else:
        try:
            st = os.stat(path)
        except OSError:
            return None  # load_spec reports it
        where = (os.path.realpath(path), st.st_mtime_ns, st.st_size)
    return (
        where,
        params,
        bool(rotor_limits),
        tuple(sorted(joints.items())),
        tuple(actuators),
        mismatch.link_length,
        mismatch.rotor_arm,
        mismatch.air_density > 0,
        mismatch.actuator_lag > 0,
    )


def check_lag(mismatch: Mismatch, timestep: float, integrator) -> None:
    """InputError when the mismatch's rotor lag is too short for the model's integrator
    at its timestep (RK4: lag >= timestep / 2.785); 0 (no lag) always passes."""
    h = float(timestep)
    if (
        mismatch.actuator_lag > 0
        and integrator == mujoco.mjtIntegrator.mjINT_RK4
        and mismatch.actuator_lag < h / _RK4_REAL_AXIS
    ):
        raise InputError(
            f"actuator_lag={mismatch.actuator_lag:g} s is below what RK4 at the model's "
            f"timestep {h:g} s integrates stably ({h / _RK4_REAL_AXIS:.2g} s = timestep / "
            f"{_RK4_REAL_AXIS}): use 0 (no lag) or at least that"
        )


def _numbers(parts: dict, mismatch: Mismatch, params, rotor_limits: bool) -> dict:
    """The numbers a variant sets (both paths of ``make_variant`` use these): the scales
    (the mismatch's, times params / the file's), the masses, the drone's inertia [3] and
    each rotor's ctrlrange (None: no limit)."""
    from quadmj.params import Params

    have = parts["file"]
    scale = {name: getattr(mismatch, name) for name in _SCALES}
    if params is not None:
        for name, key in (
            ("drone_mass", "M"),
            ("load_mass", "m"),
            ("drone_inertia", "J"),
            ("link_length", "L"),
            ("rotor_arm", "l"),
        ):
            scale[name] *= getattr(params, key) / have[key]
    ranges = []
    for gain, limited, rng in parts["actuator_file"]:
        if not rotor_limits:
            ranges.append(None)
            continue
        if params is not None:
            f_max = params.rotor_max
        elif limited == mujoco.mjtLimited.mjLIMITED_TRUE or (
            limited == mujoco.mjtLimited.mjLIMITED_AUTO and rng[1] > rng[0]
        ):
            f_max = float(rng[1]) * gain
        else:
            f_max = Params().rotor_max
        ranges.append(np.array([0.0, f_max * scale["rotor_max"] / gain]))
    return {
        "scale": scale,
        "load_mass": have["load_mass"] * scale["load_mass"],
        "drone_mass": have["drone_mass"] * scale["drone_mass"],
        "drone_inertia": have["inertia"] * scale["drone_inertia"],
        "ctrlrange": ranges,
    }


def _variant_spec(mismatch, path, params, rotor_limits, joints, actuators):
    """The edited MjSpec of a variant, and its parts (the file's own numbers, the ids)."""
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
    check_lag(mismatch, spec.option.timestep, spec.option.integrator)
    parts = {
        "file": {
            **_file_quantities(drone, load, sites),
            "load_mass": float(load.mass),
            "drone_mass": float(drone.mass),
            "inertia": np.array(drone.inertia, dtype=float),
        },
        "actuator_file": [
            (float(np.asarray(a.gear)[2]), a.ctrllimited, np.array(a.ctrlrange, dtype=float))
            for a in acts
        ],
    }
    nums = _numbers(parts, mismatch, params, rotor_limits)
    scale = nums["scale"]
    load.mass = nums["load_mass"]
    drone.mass = nums["drone_mass"]
    drone.inertia = nums["drone_inertia"]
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
    for act, rng in zip(acts, nums["ctrlrange"]):
        if rng is None:
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            continue
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = rng
    if mismatch.air_density > 0:
        spec.option.density = mismatch.air_density
        spec.option.wind = mismatch.wind_at(0.0)
        for body in (drone, load):
            for geom in body.geoms:
                geom.fluid_ellipsoid = 1.0
    if mismatch.actuator_lag > 0:
        for act in acts:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            act.dynprm = np.r_[mismatch.actuator_lag, np.zeros(len(act.dynprm) - 1)]
    return spec, parts
