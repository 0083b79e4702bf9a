"""MPC settings: the problem (horizon, bounds, weights, penalties), the QP back end and its
options, the time budget. Frozen and validated on construction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quadmj.errors import InputError
from quadmj.model import NU, NX

__all__ = ["BOUNDS", "QP_SOLVERS", "DAQPSettings", "MPCSettings", "OSQPSettings"]

INF = math.inf
BOUNDS = ("rotor", "report")
QP_SOLVERS = ("daqp", "osqp")


@dataclasses.dataclass(frozen=True)
class OSQPSettings:
    """OSQP options used for every solve (see OSQP's documentation).

    The duality-gap check of OSQP 1.x costs many iterations for little; it is off, and
    the residual tolerances are 1e-5 (see the benchmark for the inputs' distance to a
    tightly solved QP). Termination is checked every 5 iterations and rho adapted every
    25 (OSQP's default interval, 0, is chosen from measured setup time and makes the
    iteration counts vary from run to run)."""

    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 4000
    check_dualgap: bool = False
    polishing: bool = False
    adaptive_rho: bool = True
    warm_starting: bool = True
    scaling: int = 10
    rho: float = 0.1
    check_termination: int = 5
    adaptive_rho_interval: int = 25
    polish_refine_iter: int = 3

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class DAQPSettings:
    """DAQP options (see DAQP's parameters page). iter_limit bounds the active-set
    changes per solve; primal_tol is DAQP's default; the time limit is the MPC budget.
    warm_start: keep DAQP's working set from step to step (else a new setup each step).
    unconstrained_check (weights="tracking" only): first roll the LQR law out over the
    horizon; that plan is the unconstrained optimum of the QP (its terminal weight is the
    LQR cost-to-go), so where it satisfies every bound with zero slack it is the QP's
    solution and DAQP is not called."""

    iter_limit: int = 1000
    primal_tol: float = 1e-6
    dual_tol: float = 1e-12
    warm_start: bool = True
    unconstrained_check: bool = True

    def as_dict(self) -> dict:
        return {
            "iter_limit": self.iter_limit,
            "primal_tol": self.primal_tol,
            "dual_tol": self.dual_tol,
        }


@dataclasses.dataclass(frozen=True)
class MPCSettings:
    """horizon: N stages (0.2 s at dt = 0.01). bounds: "rotor" (default: each rotor
    thrust in [0, rotor_max], rotor_max None -> the design's limit, ``rotor_limit``) or
    "report" (u_min <= [Fs, Fd] <= u_max, the report's |Fs| <= 10, |Fd| <= 0.5).
    u_min, u_max [2]: the "report" input bounds [N].
    x_min, x_max [8]: soft state bounds (+-inf where unbounded). weights: "tracking" or
    "report". rho, rho2: exact-penalty weights of the slacks.

    qp: the back end, "daqp" (default: the QP condensed to the 2N inputs, dual active
    set, warm-started from the previous working set) or "osqp" (the sparse QP in states,
    inputs and slacks, ADMM). budget_ms: the time a QP may take per step (update and
    solve, wall clock) [ms]; None -> half the control period; inf -> no budget. A QP that
    fails or overruns its budget is not used: the step applies the previous plan,
    shifted (``quadmj.mpc.controller``). relinearize (DAQP only): linearize about the
    previous predicted trajectory instead of the optimal one (``quadmj.mpc.rti``).

    OSQP only: soft_row_scale multiplies the soft-bound rows (a per-row conditioning that
    OSQP's scaling does not find; it cuts the iterations where those bounds are active
    by ~2-4x). shift_warm_start: warm start from the previous solution shifted by one
    stage; the default is OSQP's own warm start from the previous solution as it is."""

    horizon: int = 20
    terminal_scale: float = 1.0  # terminal weight = terminal_scale x the LQR cost-to-go
    bounds: str = "rotor"
    rotor_max: float | None = None
    u_min: tuple[float, ...] = (-10.0, -0.5)
    u_max: tuple[float, ...] = (10.0, 0.5)
    x_min: tuple[float, ...] = (-0.1, -0.1, -0.5, -0.5, -INF, -INF, -INF, -INF)
    x_max: tuple[float, ...] = (2.1, 1.1, 0.5, 0.5, INF, INF, INF, INF)
    weights: str = "tracking"
    rho: float = 1e4
    rho2: float = 10.0
    qp: str = "daqp"
    budget_ms: float | None = None
    relinearize: bool = False
    soft_row_scale: float = 100.0
    shift_warm_start: bool = False
    osqp: OSQPSettings = dataclasses.field(default_factory=OSQPSettings)
    daqp: DAQPSettings = dataclasses.field(default_factory=DAQPSettings)

    def __post_init__(self) -> None:
        if (
            isinstance(self.horizon, bool)
            or not isinstance(self.horizon, (int, np.integer))
            or self.horizon < 1
        ):
            raise InputError(f"MPC horizon must be an integer >= 1, got {self.horizon!r}")
        for name, size in (("u_min", NU), ("u_max", NU), ("x_min", NX), ("x_max", NX)):
            value = tuple(float(v) for v in np.ravel(getattr(self, name)))
            if len(value) != size or any(np.isnan(value)):
                raise InputError(f"{name} must be {size} numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        if not np.all(np.isfinite(self.u_min + self.u_max)):
            raise InputError("input bounds must be finite")
        if np.any(np.array(self.u_min) >= np.array(self.u_max)) or np.any(
            np.array(self.x_min) >= np.array(self.x_max)
        ):
            raise InputError("every lower bound must be below its upper bound")
        if self.bounds not in BOUNDS:
            raise InputError(f"bounds must be one of {BOUNDS}, got {self.bounds!r}")
        if self.rotor_max is not None:
            _positive(self.rotor_max, "rotor_max", "a positive number of newtons")
            object.__setattr__(self, "rotor_max", float(self.rotor_max))
        if self.weights not in ("tracking", "report"):
            raise InputError(f"weights must be 'tracking' or 'report', got {self.weights!r}")
        if not (self.rho > 0 and self.rho2 >= 0):
            raise InputError("rho must be > 0 and rho2 >= 0")
        if not (np.isfinite(self.terminal_scale) and self.terminal_scale > 0):
            raise InputError(f"terminal_scale must be > 0, got {self.terminal_scale!r}")
        if self.qp not in QP_SOLVERS:
            raise InputError(f"qp must be one of {QP_SOLVERS}, got {self.qp!r}")
        if self.relinearize and self.qp != "daqp":
            raise InputError("relinearize needs qp='daqp'")
        if self.budget_ms is not None:
            if not (
                isinstance(self.budget_ms, (int, float, np.floating))
                and not isinstance(self.budget_ms, bool)
                and self.budget_ms > 0
            ):
                raise InputError(
                    f"budget_ms must be a positive number of milliseconds (or inf), "
                    f"got {self.budget_ms!r}"
                )
            object.__setattr__(self, "budget_ms", float(self.budget_ms))

    @property
    def bounded(self) -> np.ndarray:
        """Indices of the states with a finite bound."""
        lo, hi = np.array(self.x_min), np.array(self.x_max)
        return np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))

    def budget_for(self, dt: float) -> float:
        """The QP time budget [ms] for the control period dt [s]."""
        return 0.5e3 * dt if self.budget_ms is None else self.budget_ms


def _positive(value, name: str, expected: str) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.floating))
        or not (math.isfinite(value) and value > 0)
    ):
        raise InputError(f"{name} must be {expected}, got {value!r}")
