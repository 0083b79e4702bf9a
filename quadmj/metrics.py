"""Tracking metrics of a closed-loop run (``quadmj.sim.ClosedLoop``).

Errors are x - x*; the position error is |(xp, yp) - (xp*, yp*)| [m]. Settling time: the
first time after which the position error stays below ``settle_tol`` (None if it never
does). Control effort: sum |u - u*|^2 dt [N^2 s] (the deviation from the optimal inputs)
and sum |u|^2 dt. Constraint violations are measured on the true states and applied
inputs against the given bounds (0 when satisfied).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quadmj.model import STATE_NAMES

__all__ = ["percentiles", "tracking_metrics"]


def percentiles(values: Sequence[float]) -> dict[str, float]:
    """{p50, p99, max, mean} of a sample (NaN-free), or zeros for an empty one."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
    return {
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
        "mean": float(v.mean()),
    }


def _at(t: np.ndarray, values: np.ndarray, time: float) -> float | None:
    k = int(np.rint(time / (t[1] - t[0]))) if len(t) > 1 else 0
    return float(values[k]) if k < len(values) else None


def tracking_metrics(
    cl,
    *,
    x_min=None,
    x_max=None,
    u_min=None,
    u_max=None,
    settle_tol: float = 0.005,
    after: float = 5.0,
) -> dict:
    """The metrics of the module docstring as a JSON-friendly dict."""
    t, e = cl.t, cl.error
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    pos = np.hypot(e[:, 0], e[:, 1])
    worst = np.max(np.abs(e), axis=1)
    outside = np.flatnonzero(pos >= settle_tol)
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(pos) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    late = pos[t >= after]
    du = cl.u - cl.u_opt
    out = {
        "final_error": float(pos[-1]),
        "max_error": float(pos.max()),
        "rms_error": float(np.sqrt(np.mean(pos**2))),
        "max_error_after_s": {"after": after, "value": float(late.max()) if late.size else None},
        "position_error_at": {f"{s:g}s": _at(t, pos, s) for s in (1.0, 3.0, 5.0)},
        "max_state_error_at": {f"{s:g}s": _at(t, worst, s) for s in (1.0, 3.0, 5.0)},
        "settling_time_s": settling,
        "settle_tol": settle_tol,
        "per_state": {
            name: {
                "rms": float(np.sqrt(np.mean(e[:, i] ** 2))),
                "max": float(np.max(np.abs(e[:, i]))),
                "final": float(e[-1, i]),
            }
            for i, name in enumerate(STATE_NAMES)
        },
        "control_effort": float(np.sum(du**2) * dt),
        "input_energy": float(np.sum(cl.u**2) * dt),
        "max_abs_input": [float(v) for v in np.max(np.abs(cl.u), axis=0)] if len(cl.u) else [],
    }
    if x_min is not None and x_max is not None:
        lo, hi = np.asarray(x_min, float), np.asarray(x_max, float)
        with np.errstate(invalid="ignore"):
            viol = np.maximum(np.maximum(lo - cl.x, cl.x - hi), 0.0)
        out["max_state_violation"] = {
            STATE_NAMES[i]: float(np.max(viol[:, i]))
            for i in range(len(STATE_NAMES))
            if np.isfinite(lo[i]) or np.isfinite(hi[i])
        }
    if u_min is not None and u_max is not None and len(cl.u):
        lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
        out["max_input_violation"] = float(np.max(np.maximum(np.maximum(lo - cl.u, cl.u - hi), 0)))
    if getattr(cl, "x_est", None) is not None:  # output feedback (quadmj.estimation)
        from quadmj.estimation import estimation_metrics

        out["estimation"] = estimation_metrics(cl, after=after)
    st = cl.controller_stats
    if "solve_time_ms" in st:
        out["solve_time_ms"] = percentiles(st["solve_time_ms"])
        out["controller_call_ms"] = percentiles(st["call_time_ms"])
        out["osqp_iterations"] = percentiles(st["iterations"])
        out["qp_failures"] = [{"step": int(k), "status": s} for k, s in st["failures"]]
        out["fallbacks"] = int(st["fallbacks"])
        out["clipped_input_violation"] = float(st["clipped"])
        if "qp_time_ms" in st:  # MPC back ends: update + solve on the wall clock, budget
            out["qp"] = st["qp"]
            out["qp_time_ms"] = percentiles(st["qp_time_ms"])
            out["budget_ms"] = float(st["budget_ms"])
            out["budget_overruns"] = int(st["budget_overruns"])
            out["deadline_misses"] = int(st["deadline_misses"])
    return out
