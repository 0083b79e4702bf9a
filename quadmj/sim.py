"""Plants, scenarios and the closed loop.

Two plants behind one interface (``reset(x0)``, ``step(u)`` holds u for one control
period dt, ``state()`` the true state x [8]):

  ModelPlant    the analytic explicit-Euler model at dt (optionally other parameters);
  MujocoPlant   any MJCF (the twin, a ``quadmj.variants`` variant, a user file) stepped by
                MuJoCo at its own timestep, ``substeps`` = dt / timestep steps per control
                period; gusts (``Mismatch.wind_at``) are written into ``model.opt.wind``
                once per control period.

``run_closed_loop(plant, controller, x0, steps, ...)`` runs
  x_meas = x + noise;  u = controller(t, x_meas);  plant.step(u)
and returns a ``ClosedLoop`` with the trajectory and its metrics (``quadmj.metrics``). A
controller output that is not finite, or a state error beyond ``max_error``, stops the
run (status "diverged"); NaN never reaches the plant.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np

from quadmj.errors import InputError
from quadmj.io import parse_pairs
from quadmj.model import NX, STATE_NAMES, check_dt, rollout_into
from quadmj.params import Params
from quadmj.twin import TwinMap, load_model
from quadmj.variants import Mismatch, make_variant

__all__ = [
    "ClosedLoop",
    "ModelPlant",
    "MujocoPlant",
    "Scenario",
    "hold_last",
    "parse_perturbation",
    "run_closed_loop",
]


class ModelPlant:
    """The design model itself: x+ = x + dt f(x, u) with ``params``."""

    name = "model"

    def __init__(self, *, dt: float, params: Params | None = None) -> None:
        self.dt = check_dt(dt)
        self.params = params or Params()
        self._p = self.params.as_array()
        self._buf = np.empty((2, NX))
        self.x = np.zeros(NX)
        self.u_last = np.zeros(2)

    def reset(self, x0) -> None:
        self.x = np.array(x0, dtype=float)
        self.u_last = np.zeros(2)

    def step(self, u) -> None:
        rollout_into(self.x, np.asarray(u, dtype=float)[None], self._p, self.dt, self._buf)
        self.x = self._buf[1].copy()
        self.u_last = np.array(u, dtype=float)

    def state(self) -> np.ndarray:
        return self.x.copy()

    def sensor_readings(self) -> np.ndarray:
        """The clean raw sensor channels [15] (``quadmj.sensors``) computed analytically,
        under the last applied input (zero before the first step, as in MuJoCo)."""
        from quadmj.sensors import raw_channels

        return raw_channels(self.x, self.u_last, params=self.params)


class MujocoPlant:
    """A MuJoCo model as the plant. ``model``: an MjModel, or a path to an MJCF, or None
    for the shipped twin; ``mismatch`` builds a variant of the shipped (or given) model."""

    name = "mujoco"

    def __init__(
        self,
        *,
        dt: float,
        model: mujoco.MjModel | str | None = None,
        mismatch: Mismatch | None = None,
    ) -> None:
        self.dt = check_dt(dt)
        self.mismatch = mismatch or Mismatch()
        if isinstance(model, mujoco.MjModel):
            if not self.mismatch.is_nominal:
                raise InputError("pass either a compiled model or a mismatch, not both")
            self.model = model
        elif not self.mismatch.is_nominal:
            self.model = make_variant(self.mismatch, path=model)
        else:
            self.model = load_model(model)
        self.map = TwinMap(self.model)
        self.data = mujoco.MjData(self.model)
        ratio = self.dt / self.model.opt.timestep
        self.substeps = round(ratio)
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6 * ratio:
            raise InputError(
                f"the control period dt = {self.dt} s must be a whole multiple of the MuJoCo "
                f"timestep {self.model.opt.timestep} s"
            )
        self.t = 0.0

    def reset(self, x0) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.map.set_state(self.data, x0)
        self.t = 0.0
        if self.model.na:  # lagged rotors start at the hover thrust
            hover_u = np.array([Params().hover_thrust, 0.0])
            self.data.act[:] = 0.0
            acts = self.model.actuator_actadr[self.map.ctrl_ids]
            self.data.act[acts] = self.map.ctrl(hover_u)
        if self.mismatch.is_gusty:
            self.model.opt.wind[:] = self.mismatch.wind_at(0.0)
        mujoco.mj_forward(self.model, self.data)

    def step(self, u) -> None:
        if self.mismatch.is_gusty:
            self.model.opt.wind[:] = self.mismatch.wind_at(self.t)
        self.map.set_input(self.data, u)
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        self.t += self.dt

    def state(self) -> np.ndarray:
        return self.map.state(self.data)

    def sensor_readings(self) -> np.ndarray:
        """The clean raw sensor channels [15] from the MJCF's sensors (``quadmj.sensors``,
        resolved by name on first use), recomputed at the current state (``mj_forward``:
        after ``mj_step`` the sensordata belongs to the start of the last substep)."""
        if getattr(self, "sensor_map", None) is None:
            from quadmj.sensors import SensorMap

            self.sensor_map = SensorMap(self.model, self.map)
        mujoco.mj_forward(self.model, self.data)
        return self.sensor_map.read(self.data)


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
    mismatch (MuJoCo plants) and Gaussian sensor noise (std per state [8] or one number,
    seeded)."""

    perturb: Mapping[str, float] = dataclasses.field(
        default_factory=lambda: {"alpha": 0.3, "theta": 0.25}
    )
    mismatch: Mismatch = dataclasses.field(default_factory=Mismatch)
    noise_std: float | tuple[float, ...] = 0.0
    seed: int = 0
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
        if self.sensors is not None:
            parts.append(f"sensors {self.sensors} ({self.estimator})")
        return "; ".join(parts)


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    """A closed-loop run. t: [N+1] s; x: [N+1, 8] true states; x_meas: [N+1, 8] measured;
    u: [N, 2] applied inputs; x_opt: [N+1, 8], u_opt: [N, 2] the trajectory tracked;
    status: "ok" or "diverged"; controller_stats: what the controller recorded (MPC: solve
    times, iterations, failures); wall_time_s: the loop's wall time."""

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
    max_error: float = 100.0,
    progress=None,
    sensors=None,
    estimator=None,
) -> ClosedLoop:
    """Run ``controller`` on ``plant`` from x0 for ``steps`` control periods (default:
    the whole optimal trajectory, len(u_opt)). The run stops as "diverged" when the state
    is not finite or any |x - x*| exceeds ``max_error`` (m, rad, m/s, rad/s). ``progress(k,
    steps)`` is called every 100 steps (for a progress bar). ``sensors``
    (``quadmj.sensors.Sensors``) and ``estimator`` (e.g. ``quadmj.estimation.
    ExtendedKalmanFilter``, started at x_opt[0]): the controller reads the estimate from
    the plant's measurements instead of the true state (``noise_std`` is then unused)."""
    x_opt = np.asarray(x_opt, dtype=float)
    u_opt = np.asarray(u_opt, dtype=float)
    steps = len(u_opt) if steps is None else int(steps)
    if steps < 1:
        raise InputError(f"steps must be >= 1, got {steps}")
    rng = np.random.default_rng(seed)
    std = np.broadcast_to(np.asarray(noise_std, dtype=float), (NX,))
    noisy = bool(np.any(std > 0))
    X = np.full((steps + 1, NX), np.nan)
    Xm = np.full((steps + 1, NX), np.nan)
    U = np.full((steps, 2), np.nan)
    plant.reset(x0)
    controller.reset()
    fb = None
    if sensors is not None:  # output feedback: measure, estimate, control the estimate
        from quadmj.estimation import OutputFeedback

        fb = OutputFeedback(sensors, estimator, steps)
        fb.start(x_opt[0], seed)
    status, message, done = "ok", f"{steps} steps", steps
    t_wall = time.perf_counter()
    for k in range(steps):
        x = plant.state()
        X[k] = x
        Xm[k] = x + std * rng.standard_normal(NX) if noisy else x
        if fb is not None:
            Xm[k] = fb.observe(k, plant, U[k - 1] if k else None)
        if not np.all(np.isfinite(x)):
            status, message, done = "diverged", f"the plant state is not finite at step {k}", k
            break
        if np.max(np.abs(x - x_opt[min(k, len(x_opt) - 1)])) > max_error:
            status, done = "diverged", k
            message = (
                f"the tracking error exceeds {max_error:g} at step {k} (t = {k * plant.dt:g} s)"
            )
            break
        u = controller(k, Xm[k])
        if not np.all(np.isfinite(u)):
            status, message, done = "diverged", f"the controller gave {u} at step {k}", k
            break
        U[k] = u
        plant.step(u)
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
        **(fb.arrays(n) if fb is not None else {}),
    )


def hold_last(a: np.ndarray, n: int) -> np.ndarray:
    """The first n rows of a, holding its last row beyond its end."""
    if n <= len(a):
        return a[:n]
    return np.concatenate([a, np.repeat(a[-1:], n - len(a), 0)])
