"""The robust score of a campaign, and the per-run evaluation that feeds it.

Per run i (``evaluate``): its verdict, e_i = the RMS position error over the whole run [m]
(transient and steady state, ``quadmj.metrics``), and u_i = the RMS deviation of the two
rotor thrusts from the optimal ones, f - f* [N] (``quadmj.rotors.to_rotors``, as applied
by the plant). A run that diverged or raised counts as e_i = E_CAP; errors are capped at
E_CAP so that one lost run cannot swamp the others.

Over the runs of a campaign (lower is better, dimensionless)::

  score = W_FAIL * (1 - success_rate)            failures: 10 per 100 % not tracked
        + p90(e) / E_REF                         the 90th percentile of e_i, in cm
        + W_EFFORT * mean(min(u_i, U_CAP)) / U_REF   a small control-effort term

with W_FAIL = 10, E_REF = 0.01 m, E_CAP = 1 m, W_EFFORT = 0.1, U_REF = U_CAP = 0.1 N;
success_rate = share of runs with verdict ``tracked`` (``quadmj.verdict``), p90 by the
inverted CDF (``numpy.quantile(method="inverted_cdf")``, no interpolation). So one
percentage point of failures weighs as much as 1 mm of p90 RMS error, and the effort
term is ~0.01-0.05 for the gentle inputs of a tracked run: it only breaks near-ties.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["E_CAP", "E_REF", "U_REF", "W_EFFORT", "W_FAIL", "Score", "evaluate", "score"]

W_FAIL = 10.0
E_REF = 0.01
E_CAP = 1.0
W_EFFORT = 0.1
U_REF = 0.1
U_CAP = 0.1
FORMULA = (
    "score = 10 (1 - success_rate) + p90(rms_error, capped at 1 m) / 0.01 m "
    "+ 0.1 mean(min(rotor_effort, 0.1 N)) / 0.1 N"
)


def evaluate(prepared, item) -> dict[str, Any]:
    """One run of a tuning campaign (an ``evaluate`` for the campaign executors):
    ``quadmj.runs.simulate`` of the item's scenario -> a small row."""
    from quadmj.rotors import to_rotors
    from quadmj.runs import simulate

    t0 = time.perf_counter()
    res = simulate(prepared, item.scenario)
    cl, m, v = res.closed_loop, res.metrics, res.verdict
    n = len(cl.u)
    du = to_rotors(cl.u) - to_rotors(cl.u_opt[:n])
    effort = float(np.sqrt(np.mean(du**2))) if n else 0.0
    return {
        "verdict": v.verdict,
        "rms_error": float(m["rms_error"]),
        "tail_error": None if v.window_error is None else float(v.window_error),
        "max_error": float(m["max_error"]),
        "effort": effort if math.isfinite(effort) else None,
        "saturation_share": v.saturation_share,
        "wall_s": time.perf_counter() - t0,
    }


@dataclasses.dataclass(frozen=True)
class Score:
    """The score of ``runs`` rows (module docstring) and its parts: success_rate,
    error_p90 [m] (capped RMS error), effort [N] (mean capped rotor effort),
    tail_error_p90 [m] (the verdict window's max error, for reference; None if > 10 %
    of the runs lost it)."""

    score: float
    success_rate: float
    error_p90: float
    effort: float
    tail_error_p90: float | None
    runs: int
    failures: int

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _capped_error(row: dict) -> float:
    if row.get("verdict") in ("diverged", "error"):
        return E_CAP
    e = row.get("rms_error")
    if e is None or not math.isfinite(float(e)):
        return E_CAP
    return min(float(e), E_CAP)


def score(rows: Sequence[dict]) -> Score:
    """The robust score of a (possibly partial) campaign's rows."""
    if not rows:
        raise ValueError("no runs to score")
    n = len(rows)
    tracked = sum(r.get("verdict") == "tracked" for r in rows)
    e = np.array([_capped_error(r) for r in rows])
    e90 = float(np.quantile(e, 0.9, method="inverted_cdf"))
    u = [min(float(r["effort"]), U_CAP) if r.get("effort") is not None else U_CAP for r in rows]
    effort = float(np.mean(u))
    tails = [r.get("tail_error") for r in rows]
    tails = [math.inf if t is None else float(t) for t in tails]
    t90 = float(np.quantile(tails, 0.9, method="inverted_cdf"))
    rate = tracked / n
    value = W_FAIL * (1.0 - rate) + e90 / E_REF + W_EFFORT * effort / U_REF
    return Score(
        score=float(value),
        success_rate=rate,
        error_p90=e90,
        effort=effort,
        tail_error_p90=t90 if math.isfinite(t90) else None,
        runs=n,
        failures=n - tracked,
    )
