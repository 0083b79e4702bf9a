"""The verdict of a closed-loop run: did it track, and if not, why.

``judge(cl)`` reads a ``quadmj.sim.ClosedLoop`` and returns a ``Verdict``:

  tracked    the position error |p - p*| stayed <= ``tol`` (default 5 mm) over the last
             ``window`` seconds (default 5 s) of the run;
  offset     the run stayed bounded but its error over that window exceeds ``tol``;
  diverged   the run was stopped (a non-finite state, or an error beyond the divergence
             bounds of ``quadmj.sim.DIVERGENCE``), or the controller gave up.

``reasons`` lists, in short sentences, every finding behind the verdict and every
warning a user should see: the error against the tolerance, a plant that cannot hold its
own weight (the weight exceeds the thrust of both rotors at their limit: no controller
can track), the share of steps with a saturated rotor, how far the controller asked
beyond the rotor limits, the largest excess of the state box, the load's swing, failed
QPs, budget overruns, fallbacks and deadline misses (MPC). The verdict itself depends
only on the tracking error, so it is the same on any machine; solver timing is reported
beside it.

``status`` of a run (``ClosedLoop.status``) stays its mechanics: "ok" when it ran to the
end, "diverged" when the loop stopped it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from quadmj.errors import InputError
from quadmj.rotors import to_rotors

__all__ = ["VERDICTS", "Verdict", "judge"]

VERDICTS = ("tracked", "offset", "diverged")
_SAT_TOL = 1e-6  # N: a rotor within this of a limit counts as saturated


@dataclasses.dataclass(frozen=True)
class Verdict:
    """The judgement of one run; lengths in m, angles in rad, forces in N.

    verdict: one of ``VERDICTS``; reasons: short findings; tol, window: the criterion;
    window_error: the largest position error over the window; final_error; max_error;
    rotor_max_thrust: the plant's rotor limit (None: unlimited); saturation_share: share
    of steps with a rotor at a limit; max_limit_excess: how far beyond [0, rotor_max] the
    controller asked (before the plant clamped); max_box_excess: the largest excess of
    the state box; swing_max: max |alpha - alpha*|; swing_residual: half the peak-to-peak
    of alpha - alpha* over the window; feasible: whether both rotors at their limit can
    lift the plant's weight; qp_failures, deadline_misses: MPC counts (0 for LQR).
    """

    verdict: str
    reasons: tuple[str, ...]
    tol: float
    window: float
    window_error: float
    window_rms: float
    final_error: float
    max_error: float
    rotor_max_thrust: float | None
    saturation_share: float
    max_limit_excess: float
    max_box_excess: float
    swing_max: float
    swing_residual: float
    feasible: bool
    qp_failures: int = 0
    deadline_misses: int = 0

    @property
    def tracked(self) -> bool:
        return self.verdict == "tracked"

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["reasons"] = list(self.reasons)
        return out


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive number, got {value!r}")
    return value


def judge(
    cl,
    *,
    tol: float = 0.005,
    window: float = 5.0,
    x_min=None,
    x_max=None,
) -> Verdict:
    """The verdict of closed loop ``cl`` (see the module docstring). x_min, x_max [8]: the
    state box whose excess is reported (e.g. the MPC's bounds; None: not reported)."""
    tol = _check_positive("tol", tol)
    window = _check_positive("window", window)
    t, e = cl.t, cl.error
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    pos = np.hypot(e[:, 0], e[:, 1])
    finite = bool(np.all(np.isfinite(pos)))
    in_window = t >= t[-1] - window - 1e-9
    window_error = float(np.max(pos[in_window])) if finite else float("inf")
    window_rms = float(np.sqrt(np.mean(pos[in_window] ** 2))) if finite else float("inf")
    swing = e[:, 2]
    reasons: list[str] = []

    weight = getattr(cl, "weight", None)
    rotor_max = getattr(cl, "rotor_max", None)
    feasible = not (weight is not None and rotor_max is not None and weight > 2 * rotor_max)
    if not feasible:
        reasons.append(
            f"infeasible plant: its weight {weight:.3f} N exceeds the thrust of both rotors "
            f"at their limit, 2 x {rotor_max:.3f} N"
        )

    # the verdict
    if cl.status != "ok":
        verdict = "diverged"
        reasons.append(f"diverged: {cl.message}")
    elif not finite:
        verdict = "diverged"
        reasons.append("diverged: the state is not finite")
    elif window_error <= tol:
        verdict = "tracked"
        reasons.append(
            f"tracked: position error <= {_mm(window_error)} (tolerance {_mm(tol)}) over the "
            f"last {window:g} s"
        )
    else:
        verdict = "offset"
        reasons.append(
            f"offset: position error up to {_mm(window_error)} (RMS {_mm(window_rms)}) over "
            f"the last {window:g} s, above the tolerance {_mm(tol)}"
        )
    if not dt or t[-1] < window - 1e-9:
        reasons.append(f"the run is shorter than the {window:g} s window")

    # rotors
    share, excess = 0.0, 0.0
    if len(cl.u):
        f = to_rotors(cl.u)
        f_cmd = to_rotors(cl.u_cmd if getattr(cl, "u_cmd", None) is not None else cl.u)
        if rotor_max is not None:
            sat = np.any((f <= _SAT_TOL) | (f >= rotor_max - _SAT_TOL), axis=1)
            share = float(np.mean(sat))
            with np.errstate(invalid="ignore"):
                over = np.maximum(np.maximum(-f_cmd, f_cmd - rotor_max), 0.0)
            excess = float(np.nanmax(over)) if np.any(np.isfinite(over)) else 0.0
            # a controller that saturates itself reports what it asked before doing so
            excess = max(excess, float((getattr(cl, "controller_stats", {}) or {}).get(
                "max_limit_excess", 0.0)))  # fmt: skip
            if share > 0:
                reasons.append(
                    f"a rotor was at its limit [0, {rotor_max:.3f}] N in {100 * share:.1f} % "
                    "of the steps"
                )
            if excess > _SAT_TOL:
                reasons.append(f"the controller asked up to {excess:.3f} N beyond the limits")
    # the state box
    box = 0.0
    if x_min is not None and x_max is not None:
        lo, hi = np.asarray(x_min, float), np.asarray(x_max, float)
        with np.errstate(invalid="ignore"):
            viol = np.maximum(np.maximum(lo - cl.x, cl.x - hi), 0.0)
        box = float(np.nanmax(viol)) if viol.size else 0.0
        if box > 0:
            reasons.append(f"the state left its box by up to {box:.3g}")
    swing_max = float(np.nanmax(np.abs(swing))) if len(swing) else 0.0
    late = swing[in_window]
    swing_res = float(0.5 * (np.nanmax(late) - np.nanmin(late))) if late.size else 0.0
    if verdict != "tracked" and swing_res > 0.01:
        reasons.append(f"the load still swings by +-{swing_res:.3f} rad at the end")
    st = getattr(cl, "controller_stats", {}) or {}
    failures = len(st.get("failures", ()))
    misses = int(st.get("deadline_misses", 0))
    overruns = int(st.get("budget_overruns", 0))
    fallbacks = int(st.get("fallbacks", 0))
    if failures:
        reasons.append(f"{failures} QPs failed (the previous plan was used)")
    if overruns:
        reasons.append(f"{overruns} QPs overran their time budget (the previous plan was used)")
    if fallbacks:
        reasons.append(f"{fallbacks} steps applied a fallback instead of a fresh plan")
    if misses:
        reasons.append(f"{misses} solves took longer than the control period")
    return Verdict(
        verdict=verdict,
        reasons=tuple(reasons),
        tol=tol,
        window=window,
        window_error=window_error,
        window_rms=window_rms,
        final_error=float(pos[-1]),
        max_error=float(np.nanmax(pos)) if pos.size else 0.0,
        rotor_max_thrust=rotor_max,
        saturation_share=share,
        max_limit_excess=excess,
        max_box_excess=box,
        swing_max=swing_max,
        swing_residual=swing_res,
        feasible=feasible,
        qp_failures=failures,
        deadline_misses=misses,
    )


def _mm(value: float) -> str:
    return f"{value * 1e3:.3g} mm"
