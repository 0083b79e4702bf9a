"""One campaign run: a controller's prepared design on one scenario -> one database row.

``prepare_all(spec)`` calls ``quadmj.runs.prepare`` once per controller (the optimal
trajectory and the tracking design: a picklable ``quadmj.runs.Prepared``, shipped to every
worker once); ``run_one(prepared, item)`` runs one scenario with ``quadmj.runs.simulate``
(a fresh plant and controller, the closed loop, ``quadmj.verdict.judge``) and returns the
row (the columns of ``quadmj.campaign.store``). The verdict is ``track``'s: the tolerance
and window are the spec's ``tol`` and ``tol_window``. The MPC runs without a wall-clock
budget unless the spec sets ``qp_budget``: a budget makes a run's result depend on the
load of the machine that ran it (a late QP is discarded), and a campaign must give the
same rows on a laptop, a loaded pool or a cluster.
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import time
from collections.abc import Mapping
from typing import Any

__all__ = ["RunItem", "prepare_all", "run_items", "run_one", "track_settings"]


@dataclasses.dataclass(frozen=True)
class RunItem:
    """One run to do: ``run_id`` "s<scenario>-<controller>", the scenario point's values
    and seed, and the ``quadmj.sim.Scenario`` itself."""

    run_id: str
    scenario_id: int
    controller: str
    values: Mapping[str, float]
    scenario_seed: int
    scenario: Any


def track_settings(spec, controller: str, scenario=None):
    """The ``quadmj.runs.TrackSettings`` of one controller of a campaign (no extra ICs)."""
    from quadmj.mpc import MPCSettings
    from quadmj.runs import TrackSettings

    r = spec.run
    return TrackSettings(
        controller=controller,
        plant=r.plant,
        model_path=r.model_path,
        scenario=scenario,
        integral=r.integral,
        terminal=r.terminal,
        rotor_limits=r.rotor_limits,
        anti_windup=r.anti_windup,
        mpc=MPCSettings(
            horizon=r.horizon,
            weights=r.mpc_weights,
            qp=r.qp,
            bounds=r.mpc_bounds,
            relinearize=r.relinearize,
            budget_ms=math.inf if r.qp_budget is None else r.qp_budget,
        ),
        ics=(),
        duration=r.sim_duration,
        tol=r.tol,
        tol_window=r.tol_window,
    )


def run_items(spec) -> list[RunItem]:
    """Every run of the campaign: each scenario once per controller (common draws)."""
    items = []
    for point in spec.scenarios():
        scenario = spec.scenario(point)
        for c in spec.controllers:
            items.append(
                RunItem(
                    f"s{point.scenario_id:06d}-{c}",
                    point.scenario_id,
                    c,
                    dict(point.values),
                    point.scenario_seed,
                    scenario,
                )
            )
    return items


# -- the campaign's side -----------------------------------------------------------------


def prepare_all(spec) -> dict[str, Any]:
    """controller -> ``quadmj.runs.Prepared``: the optimal trajectory and the design,
    computed once per (task, controller, settings). The LQR's design is shipped without
    the linearization and cost-to-go only the MPC reads (``TrackingDesign.for_lqr``)."""
    from quadmj.runs import prepare

    task = spec.task_object()
    out = {}
    for c in spec.controllers:
        prepared = prepare(task, track_settings(spec, c))
        if c == "lqr":
            prepared = dataclasses.replace(prepared, design=prepared.design.for_lqr())
        out[c] = prepared
    return out


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_one(prepared, item: RunItem) -> dict[str, Any]:
    """Run ``item`` with ``prepared`` and return its row (see ``quadmj.campaign.store``)."""
    from quadmj.runs import simulate

    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(prepared, item.scenario)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    cl, m, v = res.closed_loop, res.metrics, res.verdict
    row: dict[str, Any] = {
        "verdict": v.verdict,
        "reasons": list(v.reasons),
        "status": cl.status,
        "message": cl.message,
        "final_error": m["final_error"],
        "rms_error": m["rms_error"],
        "max_error": m["max_error"],
        "tail_error": v.window_error,
        "settling_time_s": m.get("settling_time_s"),
        "wall_s": wall,
        "cpu_s": cpu,
        "sim_wall_s": cl.wall_time_s,
        "steps": len(cl.u),
        "real_time_factor": float(cl.t[-1] / max(cl.wall_time_s, 1e-12)),
        "saturation_share": v.saturation_share,
        "max_limit_excess": v.max_limit_excess,
        "swing_max": v.swing_max,
        "qp_failures": v.qp_failures,
        "deadline_misses": v.deadline_misses,
    }
    if "solve_time_ms" in m:
        row.update(
            solve_ms_p50=m["solve_time_ms"]["p50"],
            solve_ms_p99=m["solve_time_ms"]["p99"],
            solve_ms_max=m["solve_time_ms"]["max"],
        )
    return row
