"""The interface between the MPC controller and a QP back end.

A back end transcribes ``MPCProblem`` into its own QP (its variable layout is its own
business, named by slices) and solves it:

  backend.update(t, e0)   the QP of step t (t <= problem.last) and measured error e0 [n_e]
  sol = backend.solve()   a ``QPSolution``: status, the plan du [N, 2], slacks, timing
  backend.reset()         forget warm starts (a new run)
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

__all__ = ["QPBackend", "QPSolution"]


@dataclasses.dataclass(frozen=True)
class QPSolution:
    """ok: the QP was solved (the plan is usable). status: the solver's words. du:
    the planned input deviations [N, 2] (du_k = u_k - u*_{t+k}; NaN if not ok).
    slack_max: the largest soft-bound violation of the predicted states. iterations:
    the solver's count. solve_time_ms: the solver's own solve time [ms]."""

    ok: bool
    status: str
    du: np.ndarray
    slack_max: float
    iterations: int
    solve_time_ms: float


class QPBackend(Protocol):
    name: str

    def update(self, t: int, e0: np.ndarray) -> None: ...

    def solve(self) -> QPSolution: ...

    def reset(self) -> None: ...
