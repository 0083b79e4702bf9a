"""The MuJoCo twin: loading the MJCF and converting between MuJoCo's coordinates and the report's.

This module is the only place that knows how the report's state and input sit inside a
MuJoCo model. Joints and actuators are resolved **by name** once (``TwinMap``); signs
(joint axes along +-world x, z and +-y), offsets (the body's rest position) and whether the
load hinge is relative to the drone (a child body, as in ``models/quadrotor_load.xml``) are
read from the compiled model, so another MJCF with other axis signs maps correctly.

Report coordinates r = [xp, yp, alpha, theta] and MuJoCo joint coordinates
q = [q_xp, q_yp, q_alpha, q_theta] (at the named joints' addresses) are related by

  r = T q + r0,   r' = T q',   r'' = T q''

with T diagonal (the axis signs) plus, for a load hinged on the drone body, T[alpha, theta]
= s_theta (alpha is absolute: alpha = theta + q_alpha). Inputs: Fl = (Fs - Fd) / 2 and
Fr = (Fs + Fd) / 2 are thrusts [N]; ctrl = thrust / gear (the gear along the site's z axis).
"""

from __future__ import annotations

import contextlib
import os
import pathlib

import mujoco
import numba
import numpy as np

from quadmj.errors import InputError

__all__ = [
    "DEFAULT_ACTUATORS",
    "DEFAULT_JOINTS",
    "TwinMap",
    "default_model_path",
    "load_model",
    "load_spec",
]

#: Report coordinate -> MJCF joint name, in the default model.
DEFAULT_JOINTS = {"xp": "xp", "yp": "yp", "alpha": "alpha", "theta": "theta"}
#: MJCF actuator names of the left and right rotor thrusts.
DEFAULT_ACTUATORS = ("Fl", "Fr")

_MODEL_FILE = "quadrotor_load.xml"
_AXIS_TOL = 1e-9


def default_model_path() -> pathlib.Path:
    """Path of the shipped ``quadrotor_load.xml`` (installed as package data)."""
    with contextlib.suppress(ImportError):
        from quadmj import models  # the repository's models/ folder, installed as a package

        path = pathlib.Path(models.__file__).resolve().parent / _MODEL_FILE
        if path.is_file():
            return path
    # A plain checkout used without installing: models/ sits beside the package.
    path = pathlib.Path(__file__).resolve().parent.parent / "models" / _MODEL_FILE
    if path.is_file():
        return path
    raise FileNotFoundError(f"the shipped model {_MODEL_FILE} was not found; reinstall quadmj")


def load_spec(path: str | os.PathLike | None = None) -> mujoco.MjSpec:
    """Parse an MJCF file (default: the shipped twin) into an editable ``mujoco.MjSpec``."""
    path = pathlib.Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise InputError(f"model file not found: {path}")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:  # mujoco reports XML and schema errors as ValueError
        raise InputError(f"could not parse MJCF {path}: {' '.join(str(exc).split())}") from None


def load_model(path: str | os.PathLike | None = None) -> mujoco.MjModel:
    """Compile an MJCF file (default: the shipped twin) into a ``mujoco.MjModel``."""
    spec = load_spec(path)
    try:
        return spec.compile()
    except ValueError as exc:
        raise InputError(f"could not compile MJCF {path or default_model_path()}: {exc}") from None


def _name_or_error(model: mujoco.MjModel, objtype, name: str, kind: str, present: list[str]) -> int:
    idx = mujoco.mj_name2id(model, objtype, name)
    if idx < 0:
        raise InputError(
            f"the model has no {kind} named {name!r} (it has: {', '.join(present) or 'none'}); "
            f"quadmj needs joints {list(DEFAULT_JOINTS.values())} and actuators "
            f"{list(DEFAULT_ACTUATORS)}"
        )
    return idx


def _names(model: mujoco.MjModel, objtype, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, objtype, i) or f"#{i}" for i in range(count)]


class TwinMap:
    """Addresses of the report's coordinates in a MuJoCo model, and conversions both ways.

    Attributes:
      qpos_adr, dof_adr: int [4], addresses of (xp, yp, alpha, theta) in qpos and qvel.
      T: [4, 4] joint-to-report matrix (see the module docstring); r0: [4] offsets.
      ctrl_ids: int [2], actuator ids of (Fl, Fr); gain: [2] thrust [N] per unit ctrl.
      alpha_relative: True when the load hinge is on the drone body (alpha = theta + q).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        joints: dict[str, str] | None = None,
        actuators: tuple[str, str] = DEFAULT_ACTUATORS,
        data: mujoco.MjData | None = None,
    ) -> None:
        """``data``: an MjData of ``model`` to compute the kinematics at qpos0 in (its
        qpos is set to qpos0), instead of a new one (a plant passes its own)."""
        joints = dict(DEFAULT_JOINTS if joints is None else joints)
        if sorted(joints) != sorted(DEFAULT_JOINTS):
            raise InputError(f"joints must map exactly {sorted(DEFAULT_JOINTS)}, got {joints}")
        self.model = model
        present = _names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
        order = ("xp", "yp", "alpha", "theta")
        jid = [
            _name_or_error(model, mujoco.mjtObj.mjOBJ_JOINT, joints[k], "joint", present)
            for k in order
        ]
        want_type = (
            mujoco.mjtJoint.mjJNT_SLIDE,
            mujoco.mjtJoint.mjJNT_SLIDE,
            mujoco.mjtJoint.mjJNT_HINGE,
            mujoco.mjtJoint.mjJNT_HINGE,
        )
        for k, j, t in zip(order, jid, want_type):
            if model.jnt_type[j] != t:
                raise InputError(
                    f"joint {joints[k]!r} ({k}) must be a {t.name[6:].lower()} joint, got "
                    f"{mujoco.mjtJoint(model.jnt_type[j]).name[6:].lower()}"
                )
        self.joint_ids = np.array(jid)
        self.qpos_adr = model.jnt_qposadr[jid].copy()
        self.dof_adr = model.jnt_dofadr[jid].copy()

        present_act = _names(model, mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu)
        self.ctrl_ids = np.array(
            [
                _name_or_error(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a, "actuator", present_act)
                for a in actuators
            ]
        )
        gear = model.actuator_gear[self.ctrl_ids]
        for a, g, trn in zip(actuators, gear, model.actuator_trntype[self.ctrl_ids]):
            if trn != mujoco.mjtTrn.mjTRN_SITE or abs(g[2]) < _AXIS_TOL:
                raise InputError(
                    f"actuator {a!r} must push along its site's z axis (trntype site, gear "
                    f"'0 0 1 0 0 0'), got trntype {mujoco.mjtTrn(trn).name} and gear {g}"
                )
        self.gain = gear[:, 2].copy()

        # Signs and offsets from the kinematics at qpos0.
        if data is None:
            data = mujoco.MjData(model)
        else:
            data.qpos[:] = model.qpos0
        mujoco.mj_kinematics(model, data)
        axes = data.xaxis[jid]
        world_dir = ((0, 1), (2, 1), (1, -1), (1, -1))  # (component, sign of +report motion)
        signs = np.empty(4)
        for i, (k, (comp, pos)) in enumerate(zip(order, world_dir)):
            ax = axes[i]
            if abs(abs(ax[comp]) - 1.0) > 1e-6:
                label = "xyz"[comp]
                raise InputError(
                    f"joint {joints[k]!r} ({k}) must have its axis along world {label}, got "
                    f"{np.round(ax, 6).tolist()}"
                )
            signs[i] = pos * np.sign(ax[comp])
        drone_body = model.jnt_bodyid[jid[3]]
        load_body = model.jnt_bodyid[jid[2]]
        self.alpha_relative = self._is_descendant(model, load_body, drone_body)
        self.drone_body, self.load_body = int(drone_body), int(load_body)
        T = np.diag(signs)
        if self.alpha_relative:
            T[2, 3] = signs[3]
        self.T = T
        self.T_inv = np.linalg.inv(T)
        pivot = data.xpos[drone_body]
        hang = data.xipos[load_body] - data.xanchor[jid[2]]
        self.r0 = np.array([pivot[0], pivot[2], np.arctan2(hang[0], -hang[2]), 0.0])
        # x = Tx [q; v] + x0 over the named dofs; ctrl = Tu u.
        self.Tx = np.kron(np.eye(2), T)
        self.x0 = np.concatenate([self.r0, np.zeros(4)])
        split = np.array([[0.5, -0.5], [0.5, 0.5]])  # (Fs, Fd) -> (Fl, Fr)
        self.Tu = split / self.gain[:, None]
        self.read_limits()
        self._ids = tuple(int(i) for i in self.ctrl_ids)
        self._gain = tuple(float(g) for g in self.gain)

    def read_limits(self) -> None:
        """(Re)read the rotors' thrust range from the model's ctrlrange (after its numbers
        changed in place, ``quadmj.variants.renumber_variant``)."""
        model = self.model
        limited = model.actuator_ctrllimited[self.ctrl_ids].astype(bool)
        ranges = model.actuator_ctrlrange[self.ctrl_ids] * self.gain[:, None]
        #: per-rotor thrust range [2, 2] N ((lo, hi) of Fl, Fr; +-inf where unlimited)
        self.thrust_range = np.where(limited[:, None], np.sort(ranges, axis=1), [-np.inf, np.inf])
        self._range = tuple(float(v) for v in self.thrust_range.ravel())  # scalars, hot path

    @staticmethod
    def _is_descendant(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
        while body > 0:
            body = model.body_parentid[body]
            if body == ancestor:
                return True
        return False

    # -- state -------------------------------------------------------------------------
    def state(self, data: mujoco.MjData) -> np.ndarray:
        """The report's state x [8] from ``data.qpos``, ``data.qvel``."""
        return _state(data.qpos, data.qvel, self.qpos_adr, self.dof_adr, self.T, self.r0)

    def set_state(self, data: mujoco.MjData, x) -> None:
        """Write the report's state x [8] into ``data.qpos``, ``data.qvel``."""
        x = np.asarray(x, dtype=float)
        data.qpos[self.qpos_adr] = self.T_inv @ (x[:4] - self.r0)
        data.qvel[self.dof_adr] = self.T_inv @ x[4:]

    def accelerations(self, data: mujoco.MjData) -> np.ndarray:
        """[dvx, dvy, dw_alpha, dw_theta] from ``data.qacc`` (after ``mj_forward``)."""
        return self.T @ data.qacc[self.dof_adr]

    # -- input -------------------------------------------------------------------------
    def ctrl(self, u) -> np.ndarray:
        """Actuator controls (for ``ctrl_ids``) [2] from the report's input u = [Fs, Fd]."""
        return self.Tu @ np.asarray(u, dtype=float)

    def set_input(self, data: mujoco.MjData, u) -> None:
        """Write u = [Fs, Fd] into ``data.ctrl``."""
        data.ctrl[self.ctrl_ids] = self.Tu @ np.asarray(u, dtype=float)

    def apply(self, data: mujoco.MjData, u) -> np.ndarray:
        """``set_input`` and ``applied_input`` in one (the closed loop's hot path): writes
        u into ``data.ctrl`` and returns the input MuJoCo will apply [Fs, Fd]."""
        fs, fd = float(u[0]), float(u[1])
        fl, fr = 0.5 * (fs - fd), 0.5 * (fs + fd)
        ctrl = data.ctrl
        ctrl[self._ids[0]] = fl / self._gain[0]
        ctrl[self._ids[1]] = fr / self._gain[1]
        lo_l, hi_l, lo_r, hi_r = self._range
        fl = min(max(fl, lo_l), hi_l)
        fr = min(max(fr, lo_r), hi_r)
        return np.array([fl + fr, fr - fl])

    @property
    def rotor_max(self) -> float | None:
        """The upper thrust limit of the rotors [N] (None when unlimited)."""
        hi = float(np.min(self.thrust_range[:, 1]))
        return hi if np.isfinite(hi) else None

    def applied_input(self, u) -> np.ndarray:
        """The input [Fs, Fd] MuJoCo applies for a requested u: each rotor's thrust clamped
        to its ``thrust_range`` (MuJoCo clamps ctrl to ctrlrange)."""
        fs, fd = float(u[0]), float(u[1])
        lo_l, hi_l, lo_r, hi_r = self._range
        fl = min(max(0.5 * (fs - fd), lo_l), hi_l)
        fr = min(max(0.5 * (fs + fd), lo_r), hi_r)
        return np.array([fl + fr, fr - fl])

    def input(self, data: mujoco.MjData) -> np.ndarray:
        """The report's input [Fs, Fd] from ``data.ctrl``."""
        fl, fr = data.ctrl[self.ctrl_ids] * self.gain
        return np.array([fl + fr, fr - fl])


@numba.njit(cache=True)
def _state(qpos, qvel, qpos_adr, dof_adr, T, r0):  # pragma: no cover - compiled
    """x = [T q + r0; T v] over the named joints (one compiled call per control step)."""
    x = np.empty(8)
    for i in range(4):
        pos, vel = r0[i], 0.0
        for j in range(4):
            pos += T[i, j] * qpos[qpos_adr[j]]
            vel += T[i, j] * qvel[dof_adr[j]]
        x[i] = pos
        x[4 + i] = vel
    return x
