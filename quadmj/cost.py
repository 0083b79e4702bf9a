"""The quadratic tracking cost of the optimal control problem (report 3.2).

Sample convention (used by every solver in quadmj): a trajectory has TT states
x_0..x_{TT-1} and TT-1 inputs u_0..u_{TT-2}, i.e. X: [TT, n], U: [TT-1, m], and

  J(X, U) = sum_{t=0}^{TT-2} 1/2 (x_t - xr_t)' Q (x_t - xr_t) + 1/2 (u_t - ur_t)' R (u_t - ur_t)
            + 1/2 (x_{TT-1} - xr_{TT-1})' QT (x_{TT-1} - xr_{TT-1}).

Its gradient blocks are q_t = Q (x_t - xr_t), r_t = R (u_t - ur_t), qT = QT (x_{TT-1} - xr)
and its Hessian blocks are Q, R, QT (no cross term).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from quadmj.checks import weight_matrix
from quadmj.errors import InputError

__all__ = ["TrackingCost", "weight_matrix"]


@dataclasses.dataclass(frozen=True)
class TrackingCost:
    """J of the module docstring. Q: [n, n], R: [m, m], QT: [n, n] (diagonals accepted),
    x_ref: [TT, n], u_ref: [TT-1, m]."""

    Q: np.ndarray
    R: np.ndarray
    QT: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray

    def __post_init__(self) -> None:
        x_ref = np.ascontiguousarray(self.x_ref, dtype=np.float64)
        u_ref = np.ascontiguousarray(self.u_ref, dtype=np.float64)
        if x_ref.ndim != 2 or u_ref.ndim != 2 or len(u_ref) != len(x_ref) - 1:
            raise InputError(
                f"x_ref must be [TT, n] and u_ref [TT-1, m], got {x_ref.shape} and {u_ref.shape}"
            )
        if not (np.all(np.isfinite(x_ref)) and np.all(np.isfinite(u_ref))):
            raise InputError("x_ref and u_ref must be finite")
        n, m = x_ref.shape[1], u_ref.shape[1]
        object.__setattr__(self, "x_ref", x_ref)
        object.__setattr__(self, "u_ref", u_ref)
        object.__setattr__(self, "Q", weight_matrix(self.Q, n, "Q", definite=False))
        object.__setattr__(self, "R", weight_matrix(self.R, m, "R", definite=True))
        object.__setattr__(self, "QT", weight_matrix(self.QT, n, "QT", definite=False))

    @property
    def TT(self) -> int:
        return len(self.x_ref)

    def value(self, X: np.ndarray, U: np.ndarray) -> float:
        """J(X, U); X: [TT, n], U: [TT-1, m]. Non-finite trajectories give inf."""
        with np.errstate(over="ignore", invalid="ignore"):
            return self._value(X, U)

    def _value(self, X: np.ndarray, U: np.ndarray) -> float:
        ex = X - self.x_ref
        eu = U - self.u_ref
        J = 0.5 * (
            np.sum((ex[:-1] @ self.Q) * ex[:-1])
            + np.sum((eu @ self.R) * eu)
            + ex[-1] @ self.QT @ ex[-1]
        )
        return float(J) if np.isfinite(J) else float("inf")

    def gradients(self, X: np.ndarray, U: np.ndarray):
        """q [TT-1, n], r [TT-1, m], qT [n] (see the module docstring)."""
        ex = X - self.x_ref
        return ex[:-1] @ self.Q, (U - self.u_ref) @ self.R, self.QT @ ex[-1]
