"""Verdicts: every path, on hand-made closed loops and on real runs."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.errors import InputError
from quadmj.sim import ClosedLoop, Disturbance
from quadmj.verdict import judge

DT = 0.01
F_MAX = 0.667


def _loop(pos_error, *, status="ok", message="", u=None, u_cmd=None, weight=0.667, stats=None):
    """A closed loop whose position error along xp is ``pos_error`` [N+1] m."""
    n = len(pos_error)
    x_opt = np.zeros((n, 8))
    x = x_opt.copy()
    x[:, 0] = pos_error
    u = np.tile([0.667, 0.0], (n - 1, 1)) if u is None else u
    return ClosedLoop(
        t=np.arange(n) * DT,
        x=x,
        x_meas=x,
        u=u,
        x_opt=x_opt,
        u_opt=np.tile([0.667, 0.0], (n - 1, 1)),
        controller="test",
        plant="test",
        status=status,
        message=message,
        controller_stats=stats or {},
        wall_time_s=0.0,
        u_cmd=u if u_cmd is None else u_cmd,
        rotor_max=F_MAX,
        weight=weight,
    )


def test_tracked_offset_and_the_window():
    decay = 0.3 * np.exp(-np.arange(1001) * DT)  # 10 s: 0.3 m -> 2 mm at 5 s
    v = judge(_loop(decay))
    assert v.verdict == "tracked" and v.tracked and v.window_error < 0.005
    assert v.max_error == pytest.approx(0.3) and "tracked" in v.reasons[0]
    # the same run with a window that reaches into the transient is an offset
    v = judge(_loop(decay), window=9.0)
    assert v.verdict == "offset" and "above the tolerance" in v.reasons[0]
    # a steady 6 mm offset: bounded, above 5 mm
    v = judge(_loop(np.full(1001, 0.006)))
    assert v.verdict == "offset" and v.window_error == pytest.approx(0.006)
    assert judge(_loop(np.full(1001, 0.006)), tol=0.01).tracked


def test_a_run_that_swings_far_away_and_ends_off_is_not_ok():
    """The issue's example: 1.6 m away, ends 0.5 m off: 'offset', not 'ok'."""
    e = np.concatenate([np.linspace(0, 1.6, 500), np.linspace(1.6, 0.5, 501)])
    v = judge(_loop(e))
    assert v.verdict == "offset" and v.final_error == pytest.approx(0.5)


def test_diverged_when_stopped_or_not_finite():
    v = judge(_loop(np.linspace(0, 2.5, 200), status="diverged", message="left the bounds"))
    assert v.verdict == "diverged" and "left the bounds" in v.reasons[0]
    e = np.zeros(600)
    e[-1] = np.nan
    assert judge(_loop(e)).verdict == "diverged"


def test_infeasible_plant_is_named():
    v = judge(_loop(np.full(600, 0.3), weight=2.0 * F_MAX + 0.1))
    assert not v.feasible and v.verdict == "offset"
    assert any("infeasible plant" in r for r in v.reasons)
    assert judge(_loop(np.zeros(600))).feasible


def test_saturation_excess_and_solver_counts_are_reported():
    n = 600
    u = np.tile([0.667, 0.0], (n - 1, 1))
    u[:60] = [2 * F_MAX, 0.0]  # both rotors at the limit for 10 % of the steps
    u_cmd = u.copy()
    u_cmd[:60] = [2 * F_MAX + 0.5, 0.0]  # asked 0.25 N per rotor beyond
    stats = {"failures": [(3, "max iter")], "deadline_misses": 2, "budget_overruns": 4,
             "fallbacks": 5}  # fmt: skip
    v = judge(_loop(np.zeros(n), u=u, u_cmd=u_cmd, stats=stats))
    assert v.saturation_share == pytest.approx(60 / (n - 1))
    assert v.max_limit_excess == pytest.approx(0.25)
    assert (v.qp_failures, v.deadline_misses) == (1, 2)
    text = " ".join(v.reasons)
    assert "at its limit" in text and "QPs failed" in text and "longer than the control" in text
    assert "4 QPs overran their time budget" in text and "5 steps applied a fallback" in text


def test_state_box_and_swing():
    n = 700
    cl = _loop(np.zeros(n))
    cl.x[:, 0] = -0.15  # below xp >= -0.1 by 5 cm (and 15 cm off its reference)
    cl.x[:, 2] = 0.2 * np.sin(np.arange(n) * DT * 6)
    lo = [-0.1, -0.1, -0.5, -0.5] + [-np.inf] * 4
    hi = [2.1, 1.1, 0.5, 0.5] + [np.inf] * 4
    v = judge(cl, x_min=lo, x_max=hi)
    assert v.max_box_excess == pytest.approx(0.05)
    assert v.swing_max == pytest.approx(0.2, abs=1e-3)
    assert v.swing_residual == pytest.approx(0.2, abs=2e-3)
    assert any("swings" in r for r in v.reasons)


def test_bad_criteria_are_refused():
    for kw in ({"tol": 0}, {"tol": -1}, {"window": float("nan")}):
        with pytest.raises(InputError):
            judge(_loop(np.zeros(10)), **kw)


def test_disturbance_force_profiles_and_parsing():
    imp = Disturbance.parse("impulse:load:fx=0.05,t=10")
    assert imp.force(10.0, 0.01) == pytest.approx((5.0, 0.0))
    assert imp.force(9.99, 0.01) == (0.0, 0.0) and imp.force(10.01, 0.01) == (0.0, 0.0)
    step = Disturbance("step", "drone", fy=-0.1, t=1.0, duration=2.0)
    assert step.force(0.5, 0.01) == (0.0, 0.0) and step.force(2.0, 0.01) == (0.0, -0.1)
    assert step.force(3.0, 0.01) == (0.0, 0.0)
    per = Disturbance("periodic", fx=0.02, period=2.0)
    assert per.force(0.5, 0.01)[0] == pytest.approx(0.02)
    for bad in ("impulse", "kick:load:fx=1", "impulse:wing:fx=1", "step:load:fz=1",
                "step:load:fx=abc", "periodic:load:period=0"):  # fmt: skip
        with pytest.raises(InputError):
            Disturbance.parse(bad)


@pytest.mark.integration
def test_a_push_on_the_load_is_rejected_and_the_verdict_comes_back():
    """0.05 N s on the load at t = 10 s (task 2, MuJoCo, LQR): the error jumps, then the
    run ends tracked; without the push the error at 10.5 s is far smaller."""
    from quadmj.runs import TrackSettings, prepare, simulate
    from quadmj.sim import Scenario
    from quadmj.tasks import get_task

    prepared = prepare(get_task("2"), TrackSettings(ics=()))
    push = Scenario(disturbances=("impulse:load:fx=0.05,t=10",))
    pushed, calm = simulate(prepared, push), simulate(prepared, Scenario())
    k = int(10.5 / 0.01)
    e_push = np.hypot(*pushed.closed_loop.error[k, :2].T)
    e_calm = np.hypot(*calm.closed_loop.error[k, :2].T)
    assert e_push > 5e-3 and e_push > 20 * e_calm
    assert pushed.verdict.tracked and calm.verdict.tracked


def test_an_impossible_plant_is_not_tracked_and_exits_1(tmp_path, capsys):
    """A load three times heavier: the weight exceeds both rotors' thrust; the verdict
    says so and the CLI exits 1."""
    from quadmj.cli import main

    argv = ["track", "--task", "2", "--sim-duration", "6", "--no-video", "--no-ics",
            "--mismatch", "load_mass=3", "--out", str(tmp_path), "--json"]  # fmt: skip
    assert main(argv) == 1
    import json

    summary = json.loads(capsys.readouterr().out)
    assert summary["verdict"] != "tracked" and summary["feasible"] is False
    assert any("infeasible plant" in r for r in summary["reasons"])
