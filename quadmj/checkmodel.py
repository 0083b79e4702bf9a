"""Is the MuJoCo twin the report's system? Three comparisons with the analytic model.

(a) Accelerations. At random states and inputs, MuJoCo's ``qacc`` (``mj_forward``) mapped to
    the report's [dvx, dvy, dw_alpha, dw_theta] against f(x, u)[4:]. They must agree to
    ``accel_tol`` relative: error = max|a_mj - a| / max(max|a|, 1 m/s^2).
(b) Linearizations. ``mujoco.mjd_transitionFD`` (centred differences) of one MuJoCo step of
    length dt against the analytic A = I + dt df/dx, B = dt df/du (transitionFD does not
    support RK4: a model using RK4 is linearized with semi-implicit Euler). A step of any consistent
    integrator equals explicit Euler up to O(dt^2) (semi-implicit Euler moves positions with
    the new velocity, adding dt^2 da/dx to the position rows; RK4 adds dt^2/2 Ac^2, ...), so
    the difference must shrink as dt^2: the check measures the order p of
    max|A_mj - A| + max|B_mj - B| over dt, dt/2, dt/4 and requires p >= ``order_tol``. A twin
    with wrong physics (another mass, length or arm) differs at O(dt) and fails it.
(c) Rollouts. Open-loop runs from a perturbed hover under a zero-order-hold input, for
    explicit Euler (the design model) and MuJoCo's integrators, each against the continuous
    solution (the analytic f integrated by RK4 with 64 sub-steps per sample). Shows how the
    plant-model mismatch scales with dt; informational, not a pass/fail criterion.

(a) to (c) compare the physics, so MuJoCo's clamping of ctrl to ``ctrlrange`` is switched
off while they run (random inputs may lie outside the rotor limits). The rotor limits are
reported beside them (``rotor_range``) and compared with the design's F_max: a model
whose limits differ from ``params.rotor_max`` fails the check.
"""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numba
import numpy as np

from quadmj import model as qm
from quadmj.params import Params
from quadmj.rotors import from_rotors
from quadmj.twin import TwinMap, load_model

__all__ = ["ModelCheck", "check_model"]

_INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}


@dataclasses.dataclass(frozen=True)
class ModelCheck:
    """Outcome of ``check_model``; ``passed`` is (a) and (b) both within tolerance."""

    model_path: str
    integrator: str
    accel_samples: int
    accel_max_rel_error: float
    accel_max_abs_error: float
    accel_tol: float
    lin_integrator: str
    lin_dts: tuple[float, ...]
    lin_max_error: tuple[float, ...]
    lin_order: float
    order_tol: float
    rollout_horizon_s: float
    rollout_table: tuple[dict, ...]
    rotor_range: tuple[tuple[float, float], ...] = ()
    rotor_max_expected: float | None = None
    #: When (a) fails: which parameter most likely differs (``quadmj.identify``), as a dict.
    parameter_fit: dict | None = None

    @property
    def rotor_passed(self) -> bool:
        """The rotors' thrust ranges are [0, params.rotor_max] (or the check was not asked)."""
        if self.rotor_max_expected is None:
            return True
        return all(
            abs(lo) <= 1e-9 and abs(hi - self.rotor_max_expected) <= 1e-6 * self.rotor_max_expected
            for lo, hi in self.rotor_range
        )

    @property
    def accel_passed(self) -> bool:
        return self.accel_max_rel_error <= self.accel_tol

    @property
    def lin_passed(self) -> bool:
        return self.lin_order >= self.order_tol

    @property
    def passed(self) -> bool:
        return self.accel_passed and self.lin_passed and self.rotor_passed

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out.update(
            accel_passed=self.accel_passed,
            lin_passed=self.lin_passed,
            rotor_passed=self.rotor_passed,
            passed=self.passed,
        )
        out["rotor_range"] = [list(r) for r in self.rotor_range]
        out["rollout_table"] = list(self.rollout_table)
        return out

    def format(self) -> str:
        ok = {True: "ok", False: "FAIL"}
        lines = [
            f"model: {self.model_path} (integrator {self.integrator})",
            "",
            "check                                     measured     tolerance   result",
            f"(a) accelerations, max rel. error ({self.accel_samples} samples)"
            f"  {self.accel_max_rel_error:9.2e}   <= {self.accel_tol:7.1e}  "
            f"{ok[self.accel_passed]}",
            f"(b) linearization vs A, B: order in dt        {self.lin_order:9.2f}   "
            f">= {self.order_tol:7.2f}  {ok[self.lin_passed]}",
            f"      mjd_transitionFD of one {self.lin_integrator} step",
        ]
        for dt, err in zip(self.lin_dts, self.lin_max_error):
            lines.append(f"      dt = {dt:<8g} max|A_mj-A|+max|B_mj-B| = {err:.3e}")
        limits = ", ".join(
            f"{name} [{lo:g}, {hi:g}] N" for name, (lo, hi) in zip(("Fl", "Fr"), self.rotor_range)
        )
        expected = (
            f"[0, {self.rotor_max_expected:.5g}] N" if self.rotor_max_expected is not None else "-"
        )
        lines.append(
            f"rotor thrust limits: {limits or 'none'}   expected {expected}  "
            f"{ok[self.rotor_passed]}"
        )
        if self.parameter_fit is not None:
            lines.append(f"likely difference: {self.parameter_fit['message']}")
        if not self.rollout_table:
            lines += ["", f"twin agrees with the analytic model: {'yes' if self.passed else 'NO'}"]
            return "\n".join(lines)
        lines += [
            "",
            f"(c) open-loop rollouts over {self.rollout_horizon_s:g} s, max state deviation "
            "from the continuous solution",
            "      dt        explicit Euler   "
            + "   ".join(f"mj {k:<12}" for k in _INTEGRATORS)
            + "  Euler vs mj RK4",
        ]
        for row in self.rollout_table:
            cells = "   ".join(f"{row['mujoco_' + k]:<15.3e}" for k in _INTEGRATORS)
            lines.append(
                f"      {row['dt']:<8g}  {row['explicit_euler']:<15.3e}  {cells}"
                f"  {row['euler_vs_mujoco_rk4']:.3e}"
            )
        lines += ["", f"twin agrees with the analytic model: {'yes' if self.passed else 'NO'}"]
        return "\n".join(lines)


def _random_samples(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([-2, -2, -np.pi, -np.pi / 2, -3, -3, -10, -10])
    x = rng.uniform(lo, -lo, size=(n, qm.NX))
    u = np.column_stack([rng.uniform(0.0, 3.0, n), rng.uniform(-0.5, 0.5, n)])
    return x, u


@numba.njit(cache=True)
def _rk4_rollout(x0, U, p, dt, substeps, X):
    h = dt / substeps
    k1, k2, k3, k4 = np.empty(8), np.empty(8), np.empty(8), np.empty(8)
    x = x0.copy()
    for i in range(8):
        X[0, i] = x[i]
    for t in range(U.shape[0]):
        u = U[t]
        for _ in range(substeps):
            qm.f_into(x, u, p, k1)
            qm.f_into(x + 0.5 * h * k1, u, p, k2)
            qm.f_into(x + 0.5 * h * k2, u, p, k3)
            qm.f_into(x + h * k3, u, p, k4)
            x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        for i in range(8):
            X[t + 1, i] = x[i]


def _continuous_rollout(x0, U, params: Params, dt: float, substeps: int = 64) -> np.ndarray:
    """RK4 of the analytic f with a zero-order-hold input: X [T+1, 8]."""
    X = np.empty((len(U) + 1, qm.NX))
    _rk4_rollout(
        np.asarray(x0, dtype=float),
        np.ascontiguousarray(U, dtype=float),
        params.as_array(),
        dt,
        substeps,
        X,
    )
    return X


def _mujoco_rollout(mj_model, tmap: TwinMap, x0, U, dt, integrator) -> np.ndarray:
    m = mj_model
    saved = m.opt.timestep, m.opt.integrator
    m.opt.timestep, m.opt.integrator = dt, integrator
    try:
        d = mujoco.MjData(m)
        tmap.set_state(d, x0)
        X = np.empty((len(U) + 1, qm.NX))
        X[0] = tmap.state(d)
        for t, u in enumerate(U):
            tmap.set_input(d, u)
            mujoco.mj_step(m, d)
            X[t + 1] = tmap.state(d)
    finally:
        m.opt.timestep, m.opt.integrator = saved
    return X


def check_model(
    path: str | os.PathLike | mujoco.MjModel | None = None,
    *,
    params: Params | None = None,
    samples: int = 1000,
    seed: int = 0,
    dt: float = 0.01,
    accel_tol: float = 1e-6,
    order_tol: float = 1.8,
    rollout_horizon: float = 1.0,
    rollouts: bool = True,
    rotor_limits: bool | None = None,
) -> ModelCheck:
    """Compare the MJCF at ``path`` (default: the shipped twin; or a compiled model) with
    the analytic model at ``params``. ``rollouts=False`` skips (c) (a quick check).
    ``rotor_limits``: True requires rotor ranges [0, params.rotor_max], False none, None
    (default) checks them when the model limits its rotors."""
    params = params or Params()
    dt = qm.check_dt(dt)
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if isinstance(path, mujoco.MjModel):
        mj_model, path = path, "(compiled model)"
    else:
        mj_model = load_model(path)
    tmap = TwinMap(mj_model)
    data = mujoco.MjData(mj_model)
    rng = np.random.default_rng(seed)
    limited = bool(np.all(np.isfinite(tmap.thrust_range)))
    expect_limits = limited if rotor_limits is None else rotor_limits
    saved_flags = mj_model.opt.disableflags
    mj_model.opt.disableflags = saved_flags | mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL
    try:
        return _check(
            mj_model,
            tmap,
            data,
            rng,
            path,
            params,
            samples,
            dt,
            accel_tol,
            order_tol,
            rollout_horizon,
            rollouts,
            expect_limits,
        )
    finally:
        mj_model.opt.disableflags = saved_flags


def _check(
    mj_model, tmap, data, rng, path, params, samples, dt, accel_tol, order_tol,
    rollout_horizon, rollouts, expect_limits,
) -> ModelCheck:  # fmt: skip

    # (a) accelerations
    X, U = _random_samples(rng, samples)
    f = qm.dynamics(X, U, params=params)[:, 4:]
    a_mj = np.empty_like(f)
    for i in range(samples):
        tmap.set_state(data, X[i])
        tmap.set_input(data, U[i])
        data.act[:] = 0.0
        mujoco.mj_forward(mj_model, data)
        a_mj[i] = tmap.accelerations(data)
    abs_err = np.max(np.abs(a_mj - f), axis=1)
    rel_err = abs_err / np.maximum(np.max(np.abs(f), axis=1), 1.0)
    parameter_fit = None
    if np.max(rel_err) > accel_tol:
        from quadmj.identify import fit_parameters

        parameter_fit = fit_parameters(X, U, a_mj, params=params, explained_tol=accel_tol).to_dict()

    # (b) linearizations at a few states, three step sizes
    Xl, Ul = _random_samples(rng, 8)
    if np.all(np.isfinite(tmap.thrust_range)):
        # finite differences of a limited ctrl are one-sided near its range: stay inside
        lo, hi = tmap.thrust_range[:, 0], tmap.thrust_range[:, 1]
        Ul = from_rotors(lo + (hi - lo) * rng.uniform(0.1, 0.9, (len(Xl), 2)))
    dts = (dt, dt / 2, dt / 4)
    nv, na = mj_model.nv, mj_model.na
    rows = np.concatenate([tmap.dof_adr, nv + tmap.dof_adr])
    lin_err = []
    saved = mj_model.opt.timestep, mj_model.opt.integrator
    if mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        # mjd_transitionFD does not support RK4; linearize a semi-implicit Euler step instead.
        mj_model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    lin_integrator = mujoco.mjtIntegrator(mj_model.opt.integrator).name[6:]
    try:
        for h in dts:
            mj_model.opt.timestep = h
            A_an, B_an = qm.jacobians(Xl, Ul, dt=h, params=params)
            worst = 0.0
            for i in range(len(Xl)):
                tmap.set_state(data, Xl[i])
                tmap.set_input(data, Ul[i])
                data.act[:] = 0.0
                mujoco.mj_forward(mj_model, data)
                A = np.zeros((2 * nv + na, 2 * nv + na))
                B = np.zeros((2 * nv + na, mj_model.nu))
                mujoco.mjd_transitionFD(mj_model, data, 1e-6, True, A, B, None, None)
                A_mj = tmap.Tx @ A[np.ix_(rows, rows)] @ np.linalg.inv(tmap.Tx)
                B_mj = tmap.Tx @ B[np.ix_(rows, tmap.ctrl_ids)] @ tmap.Tu
                err = np.max(np.abs(A_mj - A_an[i])) + np.max(np.abs(B_mj - B_an[i]))
                worst = max(worst, err)
            lin_err.append(worst)
    finally:
        mj_model.opt.timestep, mj_model.opt.integrator = saved
    orders = np.log2(np.array(lin_err[:-1]) / np.maximum(np.array(lin_err[1:]), 1e-300))
    lin_order = float(np.min(orders))

    # (c) rollouts from the report's perturbed hover under a wavy input
    x0 = np.zeros(qm.NX)
    x0[2], x0[3] = 0.3, 0.25
    table = []
    for h in (0.02, 0.01, 0.005, 0.0025) if rollouts else ():
        n = round(rollout_horizon / h)
        t = np.arange(n) * h
        Uz = np.column_stack(
            [params.hover_thrust * (1 + 0.1 * np.sin(2 * np.pi * t)), 0.002 * np.cos(3 * t)]
        )
        truth = _continuous_rollout(x0, Uz, params, h)
        euler = qm.rollout(x0, Uz, dt=h, params=params)
        row = {"dt": h, "explicit_euler": float(np.max(np.abs(euler - truth)))}
        mj_runs = {}
        for name, integ in _INTEGRATORS.items():
            mj_runs[name] = _mujoco_rollout(mj_model, tmap, x0, Uz, h, integ)
            row["mujoco_" + name] = float(np.max(np.abs(mj_runs[name] - truth)))
        row["euler_vs_mujoco_rk4"] = float(np.max(np.abs(euler - mj_runs["RK4"])))
        table.append(row)

    return ModelCheck(
        model_path=str(path) if path is not None else "quadmj/models/quadrotor_load.xml",
        integrator=mujoco.mjtIntegrator(mj_model.opt.integrator).name[6:],
        accel_samples=samples,
        accel_max_rel_error=float(np.max(rel_err)),
        accel_max_abs_error=float(np.max(abs_err)),
        accel_tol=accel_tol,
        lin_integrator=lin_integrator,
        lin_dts=dts,
        lin_max_error=tuple(float(e) for e in lin_err),
        lin_order=lin_order,
        order_tol=order_tol,
        rollout_horizon_s=rollout_horizon,
        rollout_table=tuple(table),
        rotor_range=tuple((float(lo), float(hi)) for lo, hi in tmap.thrust_range),
        rotor_max_expected=params.rotor_max if expect_limits else None,
        parameter_fit=parameter_fit,
    )
