"""The MPC problem at every step, independent of its QP transcription.

Notation: e [n_e] the tracking error (``quadmj.tracking``), du = u - u*_t [2], the
horizon N. At step t (the report's 4.2, with the fixes of quadmj.mpc):

  min  sum_{k=0}^{N-1} 1/2 e_k' Q e_k + 1/2 du_k' R du_k  +  1/2 e_N' P_{t+N} e_N
       + sum_{k=1}^{N} rho 1' s_k + 1/2 rho2 |s_k|^2
  s.t. e_0 = e_measured,  e_{k+1} = A_{t+k} e_k + B_{t+k} du_k
       v_lo_{t+k} <= S du_k <= v_hi_{t+k}                        (hard)
       x_min - s_k <= x*_{t+k} + dx_k <= x_max + s_k,  s_k >= 0   (soft)

S = T (the rotor map, bounds="rotor": v = the rotor thrusts' deviation, v_lo = -T u*,
v_hi = rotor_max - T u*) or S = I (bounds="report": v_lo = u_min - u*, v_hi = u_max - u*).
"""

from __future__ import annotations

import numpy as np

from quadmj import rotors
from quadmj.model import NU, NX
from quadmj.rotors import ROTOR_MATRIX
from quadmj.tracking import TrackingDesign

from .settings import MPCSettings

__all__ = ["ROTOR_MATRIX", "MPCProblem", "rotor_limit"]

_ROTOR_INV = np.linalg.inv(ROTOR_MATRIX)


def rotor_limit(params) -> float:
    """The per-rotor thrust limit of ``params`` [N] (``Params.rotor_max``: F_max, by
    default (M + m) g, a thrust-to-weight ratio of 2)."""
    return float(params.rotor_max)


class MPCProblem:
    """The data of the MPC QP along the design, for every step.

    N, ne, nu; Q [n_e, n_e], R [2, 2], terminal [steps+1, n_e, n_e]; A [steps, n_e, n_e],
    B [steps, n_e, 2]; S, S_inv [2, 2]; v_lo, v_hi [steps, 2]; bounded [nb] (indices of
    bounded states), dx_lo, dx_hi [steps+1, nb]; rho, rho2; rotor_max (None for the
    report's bounds); last: the last step with a full horizon (steps - N).
    """

    def __init__(self, design: TrackingDesign, settings: MPCSettings) -> None:
        d, s = design, settings
        self.design, self.settings = d, s
        self.N, self.ne, self.nu = s.horizon, d.ne, NU
        self.last = d.steps - s.horizon
        self.A, self.B = d.A, d.B
        if s.weights == "report":
            Q = np.eye(d.ne)
            if d.integral:
                Q[NX:, NX:] = np.diag(d.weights.Qi)
            self.Q, self.R = Q, 0.5 * np.eye(NU)
            self.terminal = np.repeat((10.0 * np.eye(d.ne))[None], len(d.P), 0)
        else:
            scale = s.terminal_scale  # tracking.terminal_scale (1: the LQR's cost-to-go)
            self.Q, self.R = d.Q, d.R
            self.terminal = d.P if scale == 1.0 else scale * d.P
        if s.bounds == "rotor":
            self.rotor_max = s.rotor_max if s.rotor_max is not None else rotor_limit(d.params)
            self.S, self.S_inv = ROTOR_MATRIX, _ROTOR_INV
            f_ref = d.u_ref @ ROTOR_MATRIX.T
            self.v_lo, self.v_hi = -f_ref, self.rotor_max - f_ref
        else:
            self.rotor_max = None
            self.S, self.S_inv = np.eye(NU), np.eye(NU)
            self.v_lo = np.array(s.u_min) - d.u_ref
            self.v_hi = np.array(s.u_max) - d.u_ref
        self.bounded = s.bounded
        self.nb = len(self.bounded)
        lo, hi = np.array(s.x_min)[self.bounded], np.array(s.x_max)[self.bounded]
        self.dx_lo = lo - d.x_ref[:, self.bounded]  # [steps+1, nb]
        self.dx_hi = hi - d.x_ref[:, self.bounded]
        self.rho, self.rho2 = s.rho, s.rho2

    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, float]:
        """The input u [2] projected onto the hard bounds (bounds="rotor": onto the rotor
        limits as the LQR does, ``quadmj.rotors.saturate``, torque first), and the largest
        rotor (or input) bound excess before projection [N]."""
        if self.rotor_max is not None:
            fl, fr = 0.5 * (u[0] - u[1]), 0.5 * (u[0] + u[1])
            excess = max(-fl, -fr, fl - self.rotor_max, fr - self.rotor_max, 0.0)
            if excess == 0.0:  # within the limits (most steps): u as it is
                return u, 0.0
            return rotors.saturate(u, self.rotor_max), float(excess)
        lo, hi = np.array(self.settings.u_min), np.array(self.settings.u_max)
        excess = float(np.max(np.maximum(lo - u, u - hi), initial=0.0))
        return np.clip(u, lo, hi), excess
