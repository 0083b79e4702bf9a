"""Tracking design about an optimal trajectory, and the time-varying LQR (report 4.1).

The controllers are designed on the analytic model, linearized along the optimal
trajectory (x*, u*) (x*: [TT, 8], u*: [TT-1, 2]):

  dx[t+1] = A_t dx[t] + B_t du[t],   A_t = dF/dx(x*_t, u*_t), B_t = dF/du(x*_t, u*_t).

Integral action (default): the error state is augmented with the integral of the position
error, z[t+1] = z[t] + dt (p[t] - p*_t), p = (xp, yp), so the error state is
e = [dx; z] (n_e = 10) and

  A_e = [[A_t, 0], [dt C, I]],  B_e = [[B_t], [0]],  C = [I_2 0] (the position rows),

with the integral weighted by Qi in the stage and terminal costs. This removes the steady
offset that a mismatched plant (a heavier load, say) leaves under a purely proportional
law. ``integral=False`` is the report's plain TV-LQR.

The finite-horizon Riccati recursion (``quadmj.lqr``, shared with Newton) runs backwards
over the trajectory padded by ``pad`` samples and gives K_t [2, n_e] and the cost-to-go
P_t [n_e, n_e] (the MPC's terminal weight). It starts from P_end, by default
(``terminal="dare"``) the infinite-horizon cost-to-go at the final sample (scipy's
``solve_discrete_are``): the trajectories end at rest at an equilibrium and the regulator
keeps regulating there. The report's choice, P_end = QT (``terminal="QT"``), lets the
gains decay over the last seconds, and a mismatched plant then drifts off at the end
(a 30 % heavier load sinks by 2-3 cm in the last 2 s). Beyond the
end of x* the reference holds its last sample and the input its last value (the
trajectories end at rest at an equilibrium): the padding.

TV-LQR law: u_t = u*_t + K_t e_t (report (4.4)), e_t = [x_t - x*_t; z_t].
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from quadmj import lqr
from quadmj.checks import diagonal_weights, weight_matrix
from quadmj.discrete import EulerQuadrotor
from quadmj.errors import InputError
from quadmj.model import NU, NX, as_float_array, check_dt
from quadmj.params import Params

__all__ = [
    "LQRController",
    "TrackingConfig",
    "TrackingDesign",
    "TrackingWeights",
    "design_tracking",
]

_POSITION = (0, 1)


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """The tracking design's own settings (a task's ``tracking`` table, ``--set
    tracking.R=1,20``): diagonal weights Q [8], R [2], QT [8] (empty: the task's Newton
    weights, the report's choice for its LQR: ``--set tracking.Q= --set tracking.R=
    --set tracking.Qi=300,300``), Qi [2] on the integral of the position error; for the
    MPC its horizon [steps] and terminal_scale (the terminal weight is terminal_scale
    times the LQR cost-to-go).

    The defaults are chosen for robustness with rotor limits (README, "the envelope"):
    against the report's weights they weight the position 50x and its integral 100x
    (a disturbance such as a gust is rejected within the pendulum's period instead of
    drifting), the drone's pitch rate 25x and its torque input 25x (a pitch loop that
    saturates the rotors into a bang-bang limit cycle with the report's weights, and goes
    unstable with a 20-30 ms rotor lag, is damped and slower). Measured on task 2 in
    MuJoCo: every single plant change of the envelope tracked, gusts of 3 m/s 22 mm RMS
    (report weights: 55 mm, and lag, large offsets diverge)."""

    Q: tuple[float, ...] = (1000.0, 2000.0, 5.0, 5.0, 40.0, 40.0, 20.0, 100.0)
    R: tuple[float, ...] = (1.0, 50.0)
    QT: tuple[float, ...] = ()
    Qi: tuple[float, ...] = (30000.0, 30000.0)
    horizon: int = 20
    terminal_scale: float = 1.0

    def __post_init__(self) -> None:
        for name, size in (("Q", NX), ("R", NU), ("QT", NX), ("Qi", 2)):
            value = tuple(float(v) for v in np.ravel(getattr(self, name)))
            if value and (len(value) != size or not all(np.isfinite(value)) or min(value) < 0):
                raise InputError(
                    f"tracking.{name} must be {size} finite numbers >= 0 (or empty for the "
                    f"task's weights), got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, value)
        if not self.Qi:
            raise InputError("tracking.Qi must be 2 numbers >= 0")
        if self.R and min(self.R) <= 0:
            raise InputError(f"tracking.R must be > 0, got {self.R}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)):
            raise InputError(f"tracking.horizon must be an integer, got {self.horizon!r}")
        if self.horizon < 1:
            raise InputError(f"tracking.horizon must be >= 1, got {self.horizon}")
        if not (np.isfinite(self.terminal_scale) and self.terminal_scale > 0):
            raise InputError(f"tracking.terminal_scale must be > 0, got {self.terminal_scale!r}")


@dataclasses.dataclass(frozen=True)
class TrackingWeights:
    """Diagonal weights of the tracking regulator: Q [8], R [2], QT [8] on the state
    error and input deviation; Qi [2] on the integral of the position error (m s)."""

    Q: tuple[float, ...]
    R: tuple[float, ...]
    QT: tuple[float, ...]
    Qi: tuple[float, float] = (300.0, 300.0)

    def __post_init__(self) -> None:
        for name, size in (("Q", NX), ("R", NU), ("QT", NX), ("Qi", 2)):
            value = diagonal_weights(getattr(self, name), name, size, positive=name == "R")
            object.__setattr__(self, name, value)

    @classmethod
    def report(cls, task) -> TrackingWeights:
        """The report's choice: the task's Newton weights, Qi = 300 (today's integral)."""
        return cls(Q=task.Q, R=task.R, QT=task.QT, Qi=(300.0, 300.0))

    @classmethod
    def from_task(cls, task, *, Qi: tuple[float, float] | None = None) -> TrackingWeights:
        """The weights of ``task.tracking``, falling back to the task's Newton weights (the
        report's choice for its LQR); ``Qi`` overrides the integral weight."""
        cfg = getattr(task, "tracking", None) or TrackingConfig()
        return cls(
            Q=cfg.Q or task.Q,
            R=cfg.R or task.R,
            QT=cfg.QT or task.QT,
            Qi=cfg.Qi if Qi is None else Qi,
        )


@dataclasses.dataclass(frozen=True)
class TrackingDesign:
    """The linearization and the regulator along a padded optimal trajectory.

    x_ref: [N+1, 8], u_ref: [N, 2] (x*, u* padded by ``pad``); A: [N, n_e, n_e],
    B: [N, n_e, 2]; Q: [n_e, n_e], R: [2, 2], QT: [n_e, n_e]; K: [N, 2, n_e],
    P: [N+1, n_e, n_e]; n_e = 10 with integral action, else 8. TT = len(x*).
    """

    x_ref: np.ndarray
    u_ref: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    QT: np.ndarray
    K: np.ndarray
    P: np.ndarray
    dt: float
    TT: int
    integral: bool
    weights: TrackingWeights
    params: Params

    @property
    def ne(self) -> int:
        return self.A.shape[1]

    @property
    def steps(self) -> int:
        """Number of control steps along the padded trajectory."""
        return len(self.u_ref)

    def for_lqr(self) -> TrackingDesign:
        """This design without what only the MPC reads (A, B, P become empty, [0, n_e, .]):
        the LQR's x_ref, u_ref and K are the same arrays. A quarter of the size, for
        shipping LQR runs to workers."""
        ne = self.ne
        return dataclasses.replace(
            self, A=np.empty((0, ne, ne)), B=np.empty((0, ne, NU)), P=np.empty((0, ne, ne))
        )

    def error(self, t: int, x: np.ndarray, z: np.ndarray | None) -> np.ndarray:
        """e_t = [x - x*_t; z] [n_e] (z: the integral of the position error, or None)."""
        e = x - self.x_ref[min(t, len(self.x_ref) - 1)]
        return np.concatenate([e, z]) if self.integral else e

    def integrate(self, t: int, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """z[t+1] = z[t] + dt (p - p*_t)."""
        ref = self.x_ref[min(t, len(self.x_ref) - 1)]
        return z + self.dt * (x[:2] - ref[:2])


def _pad(x_opt: np.ndarray, u_opt: np.ndarray, pad: int) -> tuple[np.ndarray, np.ndarray]:
    if pad == 0:
        return x_opt, u_opt
    return (
        np.concatenate([x_opt, np.repeat(x_opt[-1:], pad, 0)]),
        np.concatenate([u_opt, np.repeat(u_opt[-1:], pad, 0)]),
    )


def _dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The infinite-horizon cost-to-go at the final equilibrium (scipy's DARE solver)."""
    import scipy.linalg

    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return 0.5 * (P + P.T)


def design_tracking(
    x_opt,
    u_opt,
    *,
    weights: TrackingWeights,
    dt: float,
    params: Params | None = None,
    integral: bool = True,
    terminal: str = "dare",
    pad: int = 0,
) -> TrackingDesign:
    """Linearize along (x*, u*) padded by ``pad`` samples and run the Riccati recursion."""
    params = params or Params()
    dt = check_dt(dt)
    x_opt = as_float_array(x_opt, "x_opt", (NX,), "optimal states [TT, 8]")
    u_opt = as_float_array(u_opt, "u_opt", (NU,), "optimal inputs [TT-1, 2]")
    if x_opt.ndim != 2 or u_opt.ndim != 2 or len(u_opt) != len(x_opt) - 1:
        raise InputError(
            f"x_opt must be [TT, 8] and u_opt [TT-1, 2], got {x_opt.shape}, {u_opt.shape}"
        )
    if isinstance(pad, bool) or not isinstance(pad, (int, np.integer)) or pad < 0:
        raise InputError(f"pad must be an integer >= 0, got {pad!r}")
    x_ref, u_ref = _pad(x_opt, u_opt, int(pad))
    A, B = EulerQuadrotor(params, dt=dt).linearize(x_ref, u_ref)
    Q = weight_matrix(weights.Q, NX, "Q", definite=False)
    QT = weight_matrix(weights.QT, NX, "QT", definite=False)
    R = weight_matrix(weights.R, NU, "R", definite=True)
    if integral:
        N = len(u_ref)
        Ae = np.zeros((N, NX + 2, NX + 2))
        Ae[:, :NX, :NX] = A
        Ae[:, NX:, NX:] = np.eye(2)
        Ae[:, NX, 0] = Ae[:, NX + 1, 1] = dt
        Be = np.zeros((N, NX + 2, NU))
        Be[:, :NX] = B
        A, B = Ae, Be
        Qi = np.diag(weights.Qi)
        Q = np.block([[Q, np.zeros((NX, 2))], [np.zeros((2, NX)), Qi]])
        QT = np.block([[QT, np.zeros((NX, 2))], [np.zeros((2, NX)), Qi]])
    if terminal == "dare":
        P_end = _dare(A[-1], B[-1], Q, R)
    elif terminal == "QT":
        P_end = QT
    else:
        raise InputError(f"terminal must be 'dare' or 'QT', got {terminal!r}")
    ric = lqr.tvlqr(A, B, Q, R, P_end)
    if not ric.ok:  # R > 0 and Q, QT >= 0 make this impossible; kept as a guard
        raise RuntimeError(f"tracking Riccati failed at stage {ric.failed_stage}")
    return TrackingDesign(
        x_ref=x_ref,
        u_ref=u_ref,
        A=A,
        B=B,
        Q=Q,
        R=R,
        QT=QT,
        K=ric.K,
        P=ric.P,
        dt=dt,
        TT=len(x_opt),
        integral=integral,
        weights=weights,
        params=params,
    )


class LQRController:
    """Time-varying LQR about the optimal trajectory: u_t = sat(u*_t + K_t e_t).

    ``rotor_max`` [N]: the rotors' thrust limit; the law's output is saturated in rotor
    space, torque first (``quadmj.rotors.saturate``: Fd kept up to +-rotor_max, Fs clipped
    to what Fd leaves), so the plant applies it as it is. None: no saturation (the
    report's unlimited rotors).

    Anti-windup (``anti_windup=True``) by conditional integration: while a rotor is
    saturated, the integral of the position error is frozen. A saturated rotor means the
    error is a transient the input cannot follow anyway; integrating it would only store
    an error the integrator must unwind once the rotor leaves its limit (the overshoot of
    wind-up). Freezing is the simplest scheme that needs no extra gain to tune, keeps the
    integrator exactly as designed whenever the rotors are free, and cannot destabilize a
    loop that is stable without saturation.

    Call ``reset()`` before a run, then ``u = ctrl(t, x_measured)`` at each step t.
    """

    def __init__(
        self,
        design: TrackingDesign,
        *,
        rotor_max: float | None = None,
        anti_windup: bool = True,
    ) -> None:
        self.design = design
        self.rotor_max = rotor_max
        self.anti_windup = anti_windup
        self.name = "lqr" + ("" if design.integral else "-plain")
        self.reset()

    def reset(self) -> None:
        d = self.design
        if getattr(self, "_table", None) is None:  # one row per step: [x*_t, u*_t, K_t]
            n = d.steps
            self._table = np.ascontiguousarray(
                np.hstack([d.x_ref[:n], d.u_ref, d.K.reshape(n, -1)])
            )
            self._cfg = np.array(
                [d.dt, float(d.integral), -1.0 if self.rotor_max is None else self.rotor_max,
                 float(self.anti_windup)]
            )  # fmt: skip
        self.z = np.zeros(2)
        self._u = np.zeros(NU)
        self._out = np.zeros(2)  # (saturated, excess) of the last step
        self.stats: dict = {"saturated_steps": 0, "max_limit_excess": 0.0}

    def kernel_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """(table [steps, 10 + 2 n_e], cfg [4]) of the compiled step ``_lqr_step``, for a
        closed loop that calls it from its own compiled code (``quadmj.sim``)."""
        return self._table, self._cfg

    def kernel_done(self, mem: np.ndarray) -> None:
        """Take back the state of such a loop: mem = [z (2), u (2), (saturated, excess)
        of the last step, saturated steps, max limit excess]."""
        self.z[:] = mem[0:2]
        self._u[:] = mem[2:4]
        self._out[:] = mem[4:6]
        self.stats["saturated_steps"] += int(mem[6])
        self.stats["max_limit_excess"] = max(self.stats["max_limit_excess"], float(mem[7]))

    def __call__(self, t: int, x: np.ndarray) -> np.ndarray:
        k = t if t < len(self._table) else len(self._table) - 1
        _lqr_step(np.asarray(x, dtype=float), self._table[k], self.z, self._cfg, self._u, self._out)
        if self._out[0]:
            self.stats["saturated_steps"] += 1
            self.stats["max_limit_excess"] = max(self.stats["max_limit_excess"], self._out[1])
        return self._u.copy()


@numba.njit(cache=True)
def _lqr_step(x, row, z, cfg, u, out):  # pragma: no cover - compiled
    """One step of ``LQRController`` (compiled). row = [x*_t (8), u*_t (2), K_t (2 x n_e)
    row-major]; cfg = [dt, integral, rotor_max (< 0: no limit), anti_windup]. Writes
    u = sat(u* + K [x - x*; z]) into ``u`` and advances z in place (frozen while
    saturated with anti-windup); out = (1 if saturated, the largest rotor excess asked
    beyond [0, rotor_max])."""
    nx = x.shape[0]
    dt, integral, rotor_max, anti_windup = cfg[0], cfg[1] > 0.0, cfg[2], cfg[3] > 0.0
    ne = nx + 2 if integral else nx
    for i in range(2):
        acc = row[nx + i]
        base = nx + 2 + i * ne
        for j in range(nx):
            acc += row[base + j] * (x[j] - row[j])
        if integral:
            acc += row[base + nx] * z[0] + row[base + nx + 1] * z[1]
        u[i] = acc
    out[0] = 0.0
    out[1] = 0.0
    if rotor_max >= 0.0:
        fl = 0.5 * (u[0] - u[1])
        fr = 0.5 * (u[0] + u[1])
        excess = max(max(-fl, -fr), max(fl - rotor_max, fr - rotor_max))
        if excess > 0.0:
            out[0] = 1.0
            out[1] = excess
            fd = min(max(u[1], -rotor_max), rotor_max)  # torque first (quadmj.rotors)
            u[0] = min(max(u[0], abs(fd)), 2.0 * rotor_max - abs(fd))
            u[1] = fd
    if integral and not (out[0] > 0.0 and anti_windup):
        z[0] += dt * (x[0] - row[0])  # z[t+1] = z[t] + dt (p - p*_t)
        z[1] += dt * (x[1] - row[1])
