"""One campaign run: a controller's prepared design on one scenario -> one database row.

``prepare_all(spec)`` computes the optimal trajectory and each controller's design once
(``Prepared``, picklable, shipped to every worker once); ``run_one(prepared, item)`` runs
one scenario and returns the row (the columns of ``quadmj.campaign.store``).

Verdict (provisional until ``quadmj.verdict.judge`` lands): "diverged" when the closed
loop stopped (non-finite or beyond the divergence bound), "tracked" when the position
error stays <= tol over the last tol_window seconds (the whole run if it is shorter),
else "offset".
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["Prepared", "RunItem", "prepare_all", "run_items", "run_one", "track_settings"]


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
        mpc=MPCSettings(horizon=r.horizon, weights=r.mpc_weights),
        ics=(),
        duration=r.sim_duration,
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


# -- provisional shim over today's API (replaced by quadmj.runs.prepare/simulate) --------


@dataclasses.dataclass(frozen=True)
class Prepared:
    """A controller's design for a task, computed once: the optimal trajectory x* [TT, 8],
    u* [TT-1, 2], the tracking design and the settings; ``steps`` control periods."""

    task: Any
    settings: Any
    x_opt: np.ndarray
    u_opt: np.ndarray
    design: Any
    steps: int


@dataclasses.dataclass(frozen=True)
class ScenarioResult:
    closed_loop: Any
    metrics: dict
    verdict: Any


@dataclasses.dataclass(frozen=True)
class _Verdict:
    verdict: str
    reasons: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "reasons": list(self.reasons)}


def _prepare(task, settings) -> Prepared:
    from quadmj.runs import RunFailed, solve_task
    from quadmj.tracking import TrackingWeights, design_tracking

    _, opt = solve_task(task)
    if not opt.converged:
        raise RunFailed(f"the optimal trajectory was not found: {opt.message}")
    design = design_tracking(
        opt.x,
        opt.u,
        weights=TrackingWeights.from_task(task, Qi=settings.Qi),
        dt=task.dt,
        params=task.params,
        integral=settings.integral,
        terminal=settings.terminal,
        pad=settings.mpc.horizon,
    )
    steps = len(opt.u)
    if settings.duration is not None:
        steps = max(1, min(steps, round(settings.duration / task.dt)))
    return Prepared(task, settings, opt.x, opt.u, design, steps)


def _simulate(prepared: Prepared, scenario, *, steps=None, tol=0.005, window=5.0):
    from quadmj.metrics import tracking_metrics
    from quadmj.runs import make_controller, make_plant
    from quadmj.sim import run_closed_loop

    settings = dataclasses.replace(prepared.settings, scenario=scenario)
    # A fresh controller per run: MPCController.reset() keeps OSQP's warm start, so a
    # reused one would make a run depend on the run before it.
    controller = make_controller(settings, prepared.design)
    plant = make_plant(settings, dt=prepared.task.dt, params=prepared.task.params)
    cl = run_closed_loop(
        plant,
        controller,
        x0=scenario.initial_state(prepared.x_opt[0]),
        x_opt=prepared.x_opt,
        u_opt=prepared.u_opt,
        steps=steps or prepared.steps,
        noise_std=scenario.noise_std,
        seed=scenario.seed,
    )
    mpc = settings.mpc
    metrics = tracking_metrics(
        cl, x_min=mpc.x_min, x_max=mpc.x_max, u_min=mpc.u_min, u_max=mpc.u_max
    )
    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    if cl.status != "ok":
        verdict = _Verdict("diverged", (cl.message,))
    else:
        tail = float(pos[cl.t >= cl.t[-1] - window - 1e-9].max())
        if tail <= tol:
            verdict = _Verdict("tracked", (f"error <= {tol:g} m over the last {window:g} s",))
        else:
            verdict = _Verdict(
                "offset", (f"error {tail:.3g} m > {tol:g} m in the last {window:g} s",)
            )
    return ScenarioResult(cl, metrics, verdict)


# -- the campaign's side -----------------------------------------------------------------


def prepare_all(spec) -> dict[str, Prepared]:
    """controller -> Prepared: the optimal trajectory and the design, computed once."""
    task = spec.task_object()
    return {c: _prepare(task, track_settings(spec, c)) for c in spec.controllers}


def _tail_error(cl, window: float) -> float:
    if cl.status != "ok":
        return float("inf")
    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    return float(pos[cl.t >= cl.t[-1] - window - 1e-9].max())


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_one(prepared: Prepared, item: RunItem, *, tol: float, window: float) -> dict[str, Any]:
    """Run ``item`` with ``prepared`` and return its row (see ``quadmj.campaign.store``)."""
    t0 = time.perf_counter()
    res = _simulate(prepared, item.scenario, tol=tol, window=window)
    wall = time.perf_counter() - t0
    cl, m, v = res.closed_loop, res.metrics, res.verdict
    vd = v.to_dict()
    row: dict[str, Any] = {
        "verdict": v.verdict,
        "reasons": list(v.reasons),
        "status": cl.status,
        "message": cl.message,
        "final_error": m["final_error"],
        "rms_error": m["rms_error"],
        "max_error": m["max_error"],
        "tail_error": _tail_error(cl, window),
        "settling_time_s": m.get("settling_time_s"),
        "wall_s": wall,
        "sim_wall_s": cl.wall_time_s,
        "steps": len(cl.u),
        "real_time_factor": float(cl.t[-1] / max(cl.wall_time_s, 1e-12)),
        "saturation_share": vd.get("saturation_share"),
        "deadline_misses": vd.get("deadline_misses"),
    }
    if "solve_time_ms" in m:
        row.update(
            solve_ms_p50=m["solve_time_ms"]["p50"],
            solve_ms_p99=m["solve_time_ms"]["p99"],
            solve_ms_max=m["solve_time_ms"]["max"],
            qp_failures=len(m["qp_failures"]),
        )
    return row
