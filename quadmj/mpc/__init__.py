"""Linear time-varying MPC about the optimal trajectory (report 4.2), in real time.

The problem (``problem``): at step t, over the horizon N, the tracking LQR's cost with its
cost-to-go P_{t+N} as terminal weight, e_0 = the measured error, the linearized dynamics
along the optimal trajectory, hard input bounds (the rotor thrusts in [0, rotor_max] by
default, or the report's |Fs| <= 10, |Fd| <= 0.5) and soft state bounds on the predicted
states with an exact L1 penalty (a perturbed start never makes the QP infeasible). With no
active constraint the MPC input is the LQR input.

Its QP transcriptions (``backend``: update for step t and the measured error, solve, the
plan), one per solver:

* ``daqp`` (default, ``daqp_backend``): condensed to the 2N inputs by a structured
  recursion along the trajectory (``condense``), solved by DAQP's dual active-set method
  from the previous working set: a bounded, small worst case.
* ``osqp`` (``osqp_backend``): the sparse QP in states, inputs and slacks, solved by
  OSQP's ADMM (the first implementation; slow tails where the soft bounds activate).

The controller (``controller``) keeps the time budget, the fallback (the previous plan,
shifted), the integral state and typed statistics.
"""

from __future__ import annotations

from .backend import QPBackend, QPSolution
from .controller import MPCController, MPCStats, make_backend
from .problem import ROTOR_MATRIX, MPCProblem, rotor_limit
from .settings import BOUNDS, QP_SOLVERS, DAQPSettings, MPCSettings, OSQPSettings

__all__ = [
    "BOUNDS",
    "QP_SOLVERS",
    "ROTOR_MATRIX",
    "DAQPSettings",
    "MPCController",
    "MPCProblem",
    "MPCSettings",
    "MPCStats",
    "OSQPSettings",
    "QPBackend",
    "QPSolution",
    "make_backend",
    "rotor_limit",
]
