"""Plants, scenarios and the closed loop.

Two plants behind one interface (``reset(x0)``, ``u_applied = step(u)`` holds u for one
control period dt, ``state()`` the true state x [8], ``rotor_max`` the rotors' thrust
limit [N] or None):

  ModelPlant    the analytic explicit-Euler model at dt (optionally other parameters),
                each rotor's thrust clipped to [0, rotor_max] as MuJoCo does;
  MujocoPlant   any MJCF (the twin, a ``quadmj.variants`` variant, a user file) stepped by
                MuJoCo at its own timestep, ``substeps`` = dt / timestep steps per control
                period. MuJoCo clamps each rotor to its actuator's ``ctrlrange``. Gusts
                (``Mismatch.wind_at``) are written into ``model.opt.wind`` and external
                ``Disturbance`` forces into ``data.xfrc_applied`` once per control period.

``run_closed_loop(plant, controller, x0, steps, ...)`` runs
  x_meas = x + noise;  u_cmd = controller(t, x_meas);  u = plant.step(u_cmd)
and returns a ``ClosedLoop`` with the trajectory (``u`` the inputs the plant applied,
``u_cmd`` what the controller asked for). A controller output that is not finite, a state
that is not finite, or an error beyond the divergence bounds stops the run (status
"diverged"); NaN never reaches the plant. ``status`` is the run's mechanics ("ok": it ran
to the end); whether it *tracked* is ``quadmj.verdict``'s to say.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import time
from collections.abc import Iterator, Mapping
from typing import Any

import mujoco
import numba
import numpy as np

from quadmj.errors import InputError
from quadmj.io import parse_pairs
from quadmj.model import NX, STATE_NAMES, check_dt, rollout_into
from quadmj.params import Params
from quadmj.rotors import clip_rotors
from quadmj.tracking import LQRController, _lqr_step
from quadmj.twin import TwinMap
from quadmj.variants import Mismatch, make_variant, renumber_variant, variant_key

__all__ = [
    "DIVERGENCE",
    "ClosedLoop",
    "Disturbance",
    "ModelPlant",
    "MujocoPlant",
    "Scenario",
    "hold_last",
    "parse_perturbation",
    "run_closed_loop",
]


class ModelPlant:
    """The design model itself: x+ = x + dt f(x, u) with ``params``; each rotor's thrust
    clipped to [0, params.rotor_max] (``rotor_limits=False``: any input, the report's)."""

    name = "model"

    def __init__(
        self, *, dt: float, params: Params | None = None, rotor_limits: bool = True
    ) -> None:
        self.dt = check_dt(dt)
        self.params = params or Params()
        self.rotor_max = self.params.rotor_max if rotor_limits else None
        self.weight = self.params.hover_thrust
        self._p = self.params.as_array()
        self._buf = np.empty((2, NX))
        self.x = np.zeros(NX)
        self.u_last = np.zeros(2)

    def reset(self, x0) -> None:
        self.x = np.array(x0, dtype=float)
        self.u_last = np.zeros(2)

    def step(self, u) -> np.ndarray:
        u = clip_rotors(u, self.rotor_max)
        rollout_into(self.x, u[None], self._p, self.dt, self._buf)
        self.x = self._buf[1].copy()
        self.u_last = np.array(u, dtype=float)
        return u

    def state(self) -> np.ndarray:
        return self.x.copy()

    def sensor_readings(
        self, *, state: bool = True, imu: bool = True, sensors: bool = True
    ) -> np.ndarray:
        """The clean raw sensor channels [15] (``quadmj.sensors``) computed analytically,
        under the last applied input (zero before the first step, as in MuJoCo); every
        channel always (``state``, ``imu``, ``sensors`` are for the MuJoCo plant's speed)."""
        from quadmj.sensors import raw_channels

        return raw_channels(self.x, self.u_last, params=self.params)


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """An external force on the drone or the load (through MuJoCo's ``xfrc_applied``, at
    the body's centre of mass, in the report's plane).

    kind: "impulse" (``fx``, ``fy`` are an impulse [N s], delivered over one control
    period at ``t``), "step" (a force [N] from ``t`` for ``duration`` s, 0 = to the end) or
    "periodic" (fx, fy [N] times sin(2 pi (t' - t) / period) from ``t`` for ``duration``).
    fx: along the report's x (world x); fy: along the report's y (up). body: drone | load.
    """

    kind: str
    body: str = "load"
    fx: float = 0.0
    fy: float = 0.0
    t: float = 0.0
    duration: float = 0.0
    period: float = 1.0

    KINDS = ("impulse", "step", "periodic")
    BODIES = ("drone", "load")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise InputError(f"disturbance kind must be one of {self.KINDS}, got {self.kind!r}")
        if self.body not in self.BODIES:
            raise InputError(f"disturbance body must be one of {self.BODIES}, got {self.body!r}")
        for name in ("fx", "fy", "t", "duration", "period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not np.isfinite(float(value)):
                raise InputError(f"disturbance {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.t < 0 or self.duration < 0 or self.period <= 0:
            raise InputError(
                f"disturbance needs t >= 0, duration >= 0 and period > 0, got t={self.t}, "
                f"duration={self.duration}, period={self.period}"
            )

    @classmethod
    def parse(cls, text: str) -> Disturbance:
        """``"impulse:load:fx=0.05,t=10"`` -> Disturbance (KIND:BODY:NAME=VALUE,...)."""
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise InputError(
                f"a disturbance is KIND:BODY[:NAME=VALUE,...], e.g. impulse:load:fx=0.05,t=10, "
                f"got {text!r}"
            )
        values = {}
        for key, value in parse_pairs(parts[2] if len(parts) == 3 else "", "disturbance").items():
            if key not in ("fx", "fy", "t", "duration", "period"):
                raise InputError(
                    f"unknown disturbance setting {key!r}; valid: fx, fy, t, duration, period"
                )
            try:
                values[key] = float(value)
            except ValueError:
                raise InputError(f"disturbance {key} must be a number, got {value!r}") from None
        return cls(kind=parts[0].strip(), body=parts[1].strip(), **values)

    def force(self, t: float, dt: float) -> tuple[float, float]:
        """The force (fx, fy) [N] held over the control period [t, t + dt)."""
        if self.kind == "impulse":
            hit = self.t - 1e-9 <= t < self.t + dt - 1e-9
            return (self.fx / dt, self.fy / dt) if hit else (0.0, 0.0)
        if t < self.t - 1e-9 or (self.duration > 0 and t >= self.t + self.duration - 1e-9):
            return (0.0, 0.0)
        if self.kind == "step":
            return (self.fx, self.fy)
        k = float(np.sin(2 * np.pi * (t - self.t) / self.period))
        return (k * self.fx, k * self.fy)

    def describe(self) -> str:
        unit = "N s" if self.kind == "impulse" else "N"
        return f"{self.kind} ({self.fx:g}, {self.fy:g}) {unit} on the {self.body} at {self.t:g} s"


class MujocoPlant:
    """A MuJoCo model as the plant.

    ``model``: an MjModel (used as it is), a path to an MJCF, or None for the shipped twin.
    Unless a compiled model is given, the plant is built by ``quadmj.variants.make_variant``:
    the shipped twin set to ``params`` (the design's parameters, so an override of the
    design applies to the plant too), then changed by ``mismatch``; a user MJCF keeps its
    own physical values. ``rotor_limits``: MuJoCo clamps each rotor to [0, F_max]
    (``Params.rotor_max`` times ``mismatch.rotor_max``); False gives the report's unlimited
    rotors. ``disturbances``: external forces (``Disturbance``). ``reuse``: a plant whose
    runs are over; when its variant has the same structure (``variants.variant_key``), its
    model and data are set to this plant's numbers in place (``renumber_variant``: the
    same model as building it) and it must not be used again.
    """

    name = "mujoco"

    def __init__(
        self,
        *,
        dt: float,
        model: mujoco.MjModel | str | None = None,
        mismatch: Mismatch | None = None,
        params: Params | None = None,
        rotor_limits: bool = True,
        disturbances: tuple[Disturbance, ...] = (),
        reuse: MujocoPlant | None = None,
    ) -> None:
        self.dt = check_dt(dt)
        self.mismatch = mismatch or Mismatch()
        self.variant_key = None
        if isinstance(model, mujoco.MjModel):
            if not self.mismatch.is_nominal or params is not None:
                raise InputError("pass either a compiled model or a mismatch/params, not both")
            self.model = model
        else:
            p = params if model is None else None
            limits = dict(params=p, rotor_limits=rotor_limits)
            self.variant_key = variant_key(self.mismatch, path=model, **limits)
            if (
                reuse is not None
                and reuse.variant_key is not None
                and reuse.variant_key == self.variant_key
                and renumber_variant(reuse.model, self.variant_key, self.mismatch, **limits)
            ):
                self.model, self.data, self.map = reuse.model, reuse.data, reuse.map
                reuse.model = reuse.data = reuse.map = reuse.variant_key = None  # spent
                self.map.read_limits()
            else:
                self.model = make_variant(self.mismatch, path=model, **limits)
        if getattr(self, "data", None) is None:
            self.data = mujoco.MjData(self.model)
            self.map = TwinMap(self.model, data=self.data)
        self.rotor_max = self.map.rotor_max
        ratio = self.dt / self.model.opt.timestep
        self.substeps = round(ratio)
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6 * ratio:
            raise InputError(
                f"the control period dt = {self.dt} s must be a whole multiple of the MuJoCo "
                f"timestep {self.model.opt.timestep} s"
            )
        self.disturbances = tuple(disturbances)
        self._bodies = {"drone": self.map.drone_body, "load": self.map.load_body}
        self.weight = float(
            self.model.body_subtreemass[self.map.drone_body] * -self.model.opt.gravity[2]
        )
        self.t = 0.0

    def physical_params(self) -> dict[str, float]:
        """What the plant is: M, m, J, L, l, g, rotor_max [SI], read from the compiled model."""
        m = self.model
        drone, load = self.map.drone_body, self.map.load_body
        sites = m.actuator_trnid[self.map.ctrl_ids, 0]
        return {
            "M": float(m.body_mass[drone]),
            "m": float(m.body_mass[load]),
            "J": float(m.body_inertia[drone][1]),
            "L": float(np.linalg.norm(m.body_ipos[load])),
            "l": float(np.mean(np.abs(m.site_pos[sites, 0]))),
            "g": float(-m.opt.gravity[2]),
            "rotor_max": self.rotor_max,
        }

    def reset(self, x0) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.map.set_state(self.data, x0)
        self.t = 0.0
        if self.model.na:  # lagged rotors start at this plant's hover thrust
            hover_u = self.map.applied_input([self.weight, 0.0])
            self.data.act[:] = 0.0
            acts = self.model.actuator_actadr[self.map.ctrl_ids]
            self.data.act[acts] = self.map.ctrl(hover_u)
        if self.mismatch.is_gusty:
            self.model.opt.wind[:] = self.mismatch.wind_at(0.0)
        mujoco.mj_forward(self.model, self.data)

    def step(self, u) -> np.ndarray:
        """Hold u = [Fs, Fd] for one control period; returns the input MuJoCo applied."""
        if self.mismatch.is_gusty:
            self.model.opt.wind[:] = self.mismatch.wind_at(self.t)
        if self.disturbances:
            xfrc = self.data.xfrc_applied
            xfrc[:] = 0.0
            for dist in self.disturbances:
                fx, fy = dist.force(self.t, self.dt)
                body = self._bodies[dist.body]
                xfrc[body, 0] += fx
                xfrc[body, 2] += fy
        applied = self.map.apply(self.data, u)
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        self.t += self.dt
        return applied

    def state(self) -> np.ndarray:
        return self.map.state(self.data)

    def sensor_readings(
        self, *, state: bool = True, imu: bool = True, sensors: bool = True
    ) -> np.ndarray:
        """The clean raw sensor channels [15] from the MJCF's sensors (``quadmj.sensors``,
        resolved by name on first use), recomputed at the current state (after
        ``mj_step`` the sensordata belongs to the start of the last substep): by
        ``mj_forward``, or with ``imu=False`` by the position stage only (kinematics and
        position sensors: the IMU channels are then stale); ``state=False`` leaves the
        state channels (the ``full`` set's) at 0; ``sensors=False`` skips the sensor stage
        (for a set that reads the state only: the physical channels are then stale)."""
        if getattr(self, "sensor_map", None) is None:
            from quadmj.sensors import SensorMap

            self.sensor_map = SensorMap(self.model, self.map)
        if imu:
            mujoco.mj_forward(self.model, self.data)
        elif sensors:
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_sensorPos(self.model, self.data)
        return self.sensor_map.read(self.data, state=state)


def parse_perturbation(spec: str | Mapping[str, float] | None) -> dict[str, float]:
    """``"alpha=0.3,theta=0.25"`` (or a mapping) -> {name: offset}, names of the state."""
    if spec is None:
        return {}
    if isinstance(spec, str):
        items = {}
        for key, value in parse_pairs(spec, "perturbation").items():
            try:
                items[key] = float(value)
            except ValueError:
                raise InputError(
                    f"perturbation value for {key!r} must be a number, got {value!r}"
                ) from None
        spec = items
    out = {}
    for key, value in spec.items():
        if key not in STATE_NAMES:
            raise InputError(
                f"unknown state {key!r} in the perturbation; valid: {', '.join(STATE_NAMES)}"
            )
        if not np.isfinite(float(value)):
            raise InputError(f"perturbation {key} must be finite, got {value!r}")
        out[key] = float(value)
    return out


@dataclasses.dataclass(frozen=True)
class Scenario:
    """What the closed loop faces: an initial-state perturbation (added to x*_0), a plant
    mismatch (MuJoCo plants), Gaussian sensor noise (std per state [8] or one number,
    seeded) and external force disturbances (MuJoCo plants)."""

    perturb: Mapping[str, float] = dataclasses.field(
        default_factory=lambda: {"alpha": 0.3, "theta": 0.25}
    )
    mismatch: Mismatch = dataclasses.field(default_factory=Mismatch)
    noise_std: float | tuple[float, ...] = 0.0
    seed: int = 0
    disturbances: tuple[Disturbance, ...] = ()
    # Output feedback (``quadmj.sensors``, ``quadmj.estimation``): sensors None reads the
    # true state (+ noise_std); else a sensor set read through an estimator ("ekf", or
    # "none" for "full"), with its SensorNoise and the filter's ProcessNoise.
    sensors: str | None = None
    estimator: str = "ekf"
    sensor_noise: Any = None
    process_noise: Any = None

    def __post_init__(self) -> None:
        from quadmj.estimation import ProcessNoise, check_output_feedback
        from quadmj.sensors import SensorNoise

        sensors, _ = check_output_feedback(self.sensors, self.estimator)
        object.__setattr__(self, "sensors", sensors)
        object.__setattr__(self, "sensor_noise", SensorNoise.parse(self.sensor_noise))
        object.__setattr__(self, "process_noise", ProcessNoise.parse(self.process_noise))
        object.__setattr__(self, "perturb", parse_perturbation(self.perturb))
        dists = tuple(Disturbance.parse(d) if isinstance(d, str) else d for d in self.disturbances)
        if not all(isinstance(d, Disturbance) for d in dists):
            raise InputError(f"disturbances must be Disturbance objects, got {dists!r}")
        object.__setattr__(self, "disturbances", dists)
        std = np.broadcast_to(np.asarray(self.noise_std, dtype=float), (NX,))
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise InputError(f"noise_std must be >= 0 and finite, got {self.noise_std!r}")

    def initial_state(self, x_opt0) -> np.ndarray:
        x0 = np.array(x_opt0, dtype=float)
        for key, value in self.perturb.items():
            x0[STATE_NAMES.index(key)] += value
        return x0

    def describe(self) -> str:
        parts = [", ".join(f"{k}0 +{v:g}" for k, v in self.perturb.items()) or "unperturbed"]
        if not self.mismatch.is_nominal:
            parts.append(self.mismatch.describe())
        if np.any(np.asarray(self.noise_std) > 0):
            parts.append(f"noise {self.noise_std}")
        parts.extend(d.describe() for d in self.disturbances)
        if self.sensors is not None:
            parts.append(f"sensors {self.sensors} ({self.estimator})")
        return "; ".join(parts)


#: Divergence bounds of the closed loop: a position error [m] and a pitch error [rad]
#: beyond which a run is stopped as "diverged", and a bound on every state error.
DIVERGENCE = {"position": 2.0, "theta": 1.5, "any": 100.0}


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    """A closed-loop run. t: [N+1] s; x: [N+1, 8] true states; x_meas: [N+1, 8] measured;
    u: [N, 2] inputs the plant applied (after its rotor limits); u_cmd: [N, 2] inputs the
    controller asked for; x_opt: [N+1, 8], u_opt: [N, 2] the trajectory tracked;
    rotor_max: the plant's rotor thrust limit [N] (None: unlimited); status: "ok" (ran to
    the end) or "diverged" (stopped, see message); controller_stats: what the controller
    recorded (MPC: solve times, iterations, failures); wall_time_s: the loop's wall time."""

    t: np.ndarray
    x: np.ndarray
    x_meas: np.ndarray
    u: np.ndarray
    x_opt: np.ndarray
    u_opt: np.ndarray
    controller: str
    plant: str
    status: str
    message: str
    controller_stats: dict
    wall_time_s: float
    u_cmd: np.ndarray | None = None
    rotor_max: float | None = None
    weight: float | None = None
    # Output feedback (``quadmj.estimation.OutputFeedback.arrays``; None without sensors):
    # y [N+1, m] measurements, x_est [N+1, 8] estimates (what the controller read),
    # est_std [N+1, 8], P [N+1, 8, 8], nis [N+1].
    y: np.ndarray | None = None
    x_est: np.ndarray | None = None
    est_std: np.ndarray | None = None
    P: np.ndarray | None = None
    nis: np.ndarray | None = None
    sensor_set: str | None = None
    sensor_channels: tuple = ()
    estimator: str | None = None
    estimator_stats: dict = dataclasses.field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        """x - x_opt [N+1, 8]."""
        return self.x - self.x_opt


@contextlib.contextmanager
def paused_gc() -> Iterator[None]:
    """Python's cyclic garbage collector paused for the block, restored after it
    (reference counting still frees memory at once). A closed loop runs under it: a full
    collection of a process holding a design and a few runs takes ~50 ms here (~130k
    tracked objects), five control periods, and would land in whichever step it met."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def run_closed_loop(
    plant,
    controller,
    *,
    x0,
    x_opt,
    u_opt,
    steps: int | None = None,
    noise_std: float | tuple[float, ...] = 0.0,
    seed: int = 0,
    divergence: Mapping[str, float] | None = None,
    progress=None,
    sensors=None,
    estimator=None,
    fast: bool = True,
) -> ClosedLoop:
    """Run ``controller`` on ``plant`` from x0 for ``steps`` control periods (default:
    the whole optimal trajectory, len(u_opt)). The run stops as "diverged" when the state
    is not finite or its error leaves ``divergence`` (default ``DIVERGENCE``: position
    error [m], |theta - theta*| [rad], any |x - x*|). ``progress(k, steps)`` is called
    every 100 steps (for a progress bar). ``sensors`` (``quadmj.sensors.Sensors``) and
    ``estimator`` (e.g. ``quadmj.estimation.ExtendedKalmanFilter``, started at x_opt[0]):
    the controller reads the estimate from the plant's measurements instead of the true
    state (``noise_std`` is then unused).

    ``fast``: the LQR on a MuJoCo plant without gusts, force disturbances or sensors runs
    each control period as ONE compiled call (state, divergence check, noise, LQR law,
    ctrl, log row; ``_run_fused``) around ``mj_step``: the same arithmetic in the same
    order as the general loop (``fast=False``), so the same closed loop bit for bit."""
    x_opt = np.asarray(x_opt, dtype=float)
    u_opt = np.asarray(u_opt, dtype=float)
    steps = len(u_opt) if steps is None else int(steps)
    if steps < 1:
        raise InputError(f"steps must be >= 1, got {steps}")
    bounds = {**DIVERGENCE, **(divergence or {})}
    pos2, th_max, any_max = bounds["position"] ** 2, bounds["theta"], bounds["any"]
    rng = np.random.default_rng(seed)
    std = np.broadcast_to(np.asarray(noise_std, dtype=float), (NX,))
    noisy = bool(np.any(std > 0))
    X = np.full((steps + 1, NX), np.nan)
    Xm = np.full((steps + 1, NX), np.nan)
    U = np.full((steps, 2), np.nan)
    Uc = np.full((steps, 2), np.nan)
    last = len(x_opt) - 1
    plant.reset(x0)
    controller.reset()
    fb = None
    if sensors is not None:  # output feedback: measure, estimate, control the estimate
        from quadmj.estimation import OutputFeedback

        fb = OutputFeedback(sensors, estimator, steps)
        fb.start(x_opt[0], seed)
    status, message, done = "ok", f"{steps} steps", steps
    if fast and fb is None and _fusable(plant, controller):
        with paused_gc():
            return _run_fused(
                plant, controller, x_opt=x_opt, u_opt=u_opt, steps=steps, bounds=bounds,
                std=std if noisy else None, rng=rng, progress=progress,
            )  # fmt: skip
    with paused_gc():  # no collection pause inside the real-time loop
        t_wall = time.perf_counter()
        for k in range(steps):
            x = plant.state()
            X[k] = x
            code = _leaves_bounds(x, x_opt[k if k < last else last], pos2, th_max, any_max)
            if code == 1:  # the position or pitch bound (NaN fails it too)
                status, done = "diverged", k
                message = (
                    f"the plant state is not finite at step {k}"
                    if not np.all(np.isfinite(x))
                    else f"the error leaves the divergence bounds (position {bounds['position']:g} "
                    f"m, theta {th_max:g} rad) at t = {k * plant.dt:g} s"
                )
                break
            if code == 2:
                status, done = "diverged", k
                message = f"a state error exceeds {any_max:g} at t = {k * plant.dt:g} s"
                break
            xm = x + std * rng.standard_normal(NX) if noisy else x
            if fb is not None:  # the controller reads the estimate from the measurements
                xm = fb.observe(k, plant, U[k - 1] if k else None)
            Xm[k] = xm
            u = controller(k, xm)
            if not (math.isfinite(u[0]) and math.isfinite(u[1])):
                status, message, done = "diverged", f"the controller gave {u} at step {k}", k
                break
            Uc[k] = u
            U[k] = plant.step(u)
            if progress is not None and k % 100 == 0:
                progress(k, steps)
        else:
            X[steps] = plant.state()
            Xm[steps] = X[steps] if fb is None else fb.observe(steps, plant, U[steps - 1])
            if not np.all(np.isfinite(X[steps])):
                status, message = "diverged", "the plant state is not finite at the end"
        wall = time.perf_counter() - t_wall
    if progress is not None:
        progress(steps, steps)
    dt = plant.dt
    n = done + 1
    ref_x = hold_last(x_opt, n)
    ref_u = hold_last(u_opt, max(n - 1, 0))
    return ClosedLoop(
        t=np.arange(n) * dt,
        x=X[:n],
        x_meas=Xm[:n],
        u=U[: n - 1],
        x_opt=ref_x,
        u_opt=ref_u,
        controller=getattr(controller, "name", type(controller).__name__),
        plant=getattr(plant, "name", type(plant).__name__),
        status=status,
        message=message,
        controller_stats=dict(getattr(controller, "stats", {})),
        wall_time_s=wall,
        u_cmd=Uc[: n - 1],
        rotor_max=getattr(plant, "rotor_max", None),
        weight=getattr(plant, "weight", None),
        **(fb.arrays(n) if fb is not None else {}),
    )


def _fusable(plant, controller) -> bool:
    """The fused loop covers the LQR on a MuJoCo plant with no gusts or force disturbances
    (those are written per period in Python; the general loop runs them)."""
    return (
        type(plant) is MujocoPlant
        and type(controller) is LQRController
        and not plant.mismatch.is_gusty
        and not plant.disturbances
    )


# The fused period's work vector: the constants of a run (addresses as floats), then the
# LQR's memory (_P_MEM: z [2], u [2], (saturated, excess) of the step, saturated steps,
# max excess). One vector, one argument: each argument costs the compiled call ~0.1 us.
_P_QPOS, _P_DOF, _P_T, _P_R0, _P_CTRL, _P_GAIN, _P_RANGE = 0, 4, 8, 24, 28, 30, 32
_P_BOUNDS, _P_LQR, _P_NOISY, _P_MEM, _P_SIZE = 36, 39, 43, 44, 52
# Columns of the fused log [steps + 1, 28]: x, x_meas (holding the noise until the period
# adds it to x), u (applied), u_cmd, x* (the reference of the divergence check).
_L_X, _L_XM, _L_U, _L_UC, _L_REF, _L_SIZE = 0, 8, 16, 18, 20, 28


def _run_fused(plant, controller, *, x_opt, u_opt, steps, bounds, std, rng, progress):
    """``run_closed_loop`` of an LQR on a MuJoCo plant (``_fusable``): per control period
    one ``_fused_period`` call, then ``mj_step(model, data, nstep=substeps)``. Noise
    (``std`` [8] or None) is drawn up front, [steps, 8] from ``rng``: the same numbers
    as one draw of 8 per period."""
    tm, model, data = plant.map, plant.model, plant.data
    work = np.empty(_P_SIZE)
    work[_P_QPOS : _P_QPOS + 4] = tm.qpos_adr
    work[_P_DOF : _P_DOF + 4] = tm.dof_adr
    work[_P_T : _P_T + 16] = tm.T.ravel()
    work[_P_R0 : _P_R0 + 4] = tm.r0
    work[_P_CTRL : _P_CTRL + 2] = tm.ctrl_ids
    work[_P_GAIN : _P_GAIN + 2] = tm.gain
    work[_P_RANGE : _P_RANGE + 4] = tm.thrust_range.ravel()
    work[_P_BOUNDS : _P_BOUNDS + 3] = bounds["position"] ** 2, bounds["theta"], bounds["any"]
    table, cfg = controller.kernel_tables()
    work[_P_LQR : _P_LQR + 4] = cfg
    work[_P_NOISY] = std is not None
    work[_P_MEM:] = 0.0
    log = np.full((steps + 1, _L_SIZE), np.nan)
    log[:, _L_REF:] = hold_last(x_opt, steps + 1)
    if std is not None:
        log[:steps, _L_XM : _L_XM + NX] = std * rng.standard_normal((steps, NX))
    qpos, qvel, ctrl, nstep = data.qpos, data.qvel, data.ctrl, plant.substeps
    step, period = mujoco.mj_step, _fused_period
    status, message, done = "ok", f"{steps} steps", steps
    t_wall = time.perf_counter()
    for k in range(steps):
        code = period(k, qpos, qvel, ctrl, work, table, log)
        if code:
            status, done = "diverged", k
            log[k + (code == 3) :, _L_XM : _L_XM + NX] = np.nan  # unused noise
            x = log[k, _L_X : _L_X + NX]
            if code == 1:
                message = (
                    f"the plant state is not finite at step {k}"
                    if not np.all(np.isfinite(x))
                    else f"the error leaves the divergence bounds (position "
                    f"{bounds['position']:g} m, theta {bounds['theta']:g} rad) at t = "
                    f"{k * plant.dt:g} s"
                )
            elif code == 2:
                message = f"a state error exceeds {bounds['any']:g} at t = {k * plant.dt:g} s"
            else:
                message = f"the controller gave {work[_P_MEM + 2 : _P_MEM + 4]} at step {k}"
            break
        step(model, data, nstep=nstep)
        if progress is not None and k % 100 == 0:
            progress(k, steps)
    t, dt = plant.t, plant.dt
    for _ in range(done):  # the plant's clock, as its own step() advances it
        t += dt
    plant.t = t
    if done == steps:
        x = plant.state()
        log[steps, _L_X : _L_X + NX] = x
        log[steps, _L_XM : _L_XM + NX] = x
        if not np.all(np.isfinite(x)):
            status, message = "diverged", "the plant state is not finite at the end"
    wall = time.perf_counter() - t_wall
    controller.kernel_done(work[_P_MEM:])
    if progress is not None:
        progress(steps, steps)
    n = done + 1
    return ClosedLoop(
        t=np.arange(n) * plant.dt,
        x=log[:n, _L_X : _L_X + NX].copy(),
        x_meas=log[:n, _L_XM : _L_XM + NX].copy(),
        u=log[: n - 1, _L_U : _L_U + 2].copy(),
        x_opt=hold_last(x_opt, n),
        u_opt=hold_last(u_opt, max(n - 1, 0)),
        controller=controller.name,
        plant=plant.name,
        status=status,
        message=message,
        controller_stats=dict(controller.stats),
        wall_time_s=wall,
        u_cmd=log[: n - 1, _L_UC : _L_UC + 2].copy(),
        rotor_max=plant.rotor_max,
        weight=plant.weight,
    )


@numba.njit(cache=True)
def _fused_period(k, qpos, qvel, ctrl, work, table, log):  # pragma: no cover - compiled
    """One control period of ``_run_fused`` (compiled): x from qpos/qvel (the arithmetic
    of ``twin._state``) into log row k, the divergence check against the row's x*
    (``_leaves_bounds``), x_meas = x + noise, the LQR law (``tracking._lqr_step``) and
    its saturation statistics, the finite check, ctrl and the applied input (the
    arithmetic of ``TwinMap.apply``). Returns 0 (go on: step the plant), or the reason to
    stop: 1, 2 (``_leaves_bounds``), 3 (the controller's output not finite)."""
    row = log[k]
    for i in range(4):
        pos, vel = work[_P_R0 + i], 0.0
        for j in range(4):
            t = work[_P_T + 4 * i + j]
            pos += t * qpos[int(work[_P_QPOS + j])]
            vel += t * qvel[int(work[_P_DOF + j])]
        row[_L_X + i] = pos
        row[_L_X + 4 + i] = vel
    x = row[_L_X : _L_X + 8]
    code = _leaves_bounds(
        x, row[_L_REF : _L_REF + 8], work[_P_BOUNDS], work[_P_BOUNDS + 1], work[_P_BOUNDS + 2]
    )
    if code:
        return code
    xm = row[_L_XM : _L_XM + 8]
    if work[_P_NOISY] > 0.0:  # the column holds the noise: x_meas = x + noise
        for i in range(8):
            xm[i] = x[i] + xm[i]
    else:
        xm[:] = x
    n = table.shape[0]
    mem = work[_P_MEM:]
    u, out = mem[2:4], mem[4:6]
    _lqr_step(xm, table[k if k < n else n - 1], mem[0:2], work[_P_LQR : _P_LQR + 4], u, out)
    if out[0] > 0.0:
        mem[6] += 1.0
        mem[7] = max(mem[7], out[1])
    if not (math.isfinite(u[0]) and math.isfinite(u[1])):
        return 3
    row[_L_UC] = u[0]
    row[_L_UC + 1] = u[1]
    fs, fd = u[0], u[1]
    fl, fr = 0.5 * (fs - fd), 0.5 * (fs + fd)
    ctrl[int(work[_P_CTRL])] = fl / work[_P_GAIN]
    ctrl[int(work[_P_CTRL + 1])] = fr / work[_P_GAIN + 1]
    fl = min(max(fl, work[_P_RANGE]), work[_P_RANGE + 1])
    fr = min(max(fr, work[_P_RANGE + 2]), work[_P_RANGE + 3])
    row[_L_U] = fl + fr
    row[_L_U + 1] = fr - fl
    return 0


@numba.njit(cache=True)
def _leaves_bounds(x, x_ref, pos2, theta_max, any_max):  # pragma: no cover - compiled
    """0 inside the divergence bounds; 1 beyond the position / pitch bound or not finite;
    2 beyond the bound on every state error."""
    ex, ey = x[0] - x_ref[0], x[1] - x_ref[1]
    if not (ex * ex + ey * ey <= pos2 and abs(x[3] - x_ref[3]) <= theta_max):
        return 1
    for i in range(x.shape[0]):
        if not abs(x[i] - x_ref[i]) <= any_max:
            return 2
    return 0


def hold_last(a: np.ndarray, n: int) -> np.ndarray:
    """The first n rows of a, holding its last row beyond its end."""
    if n <= len(a):
        return a[:n]
    return np.concatenate([a, np.repeat(a[-1:], n - len(a), 0)])
