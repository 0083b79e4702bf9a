"""MPC: both QP back ends against LQR and an independent tightly solved QP, the
condensing recursion, update == rebuild, budgets, fallbacks, deadline counts."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_reference import T_ROTOR, reference_plan

from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.mpc import (
    DAQPSettings,
    MPCController,
    MPCProblem,
    MPCSettings,
    OSQPSettings,
    make_backend,
    rotor_limit,
)
from quadmj.mpc.condense import Condenser, condense, condense_plain
from quadmj.runs import solve_task
from quadmj.sim import ModelPlant, MujocoPlant, Scenario, run_closed_loop
from quadmj.tasks import get_task
from quadmj.tracking import LQRController, TrackingWeights, design_tracking

TIGHT = OSQPSettings(
    eps_abs=1e-10, eps_rel=1e-10, max_iter=200_000, polishing=True, polish_refine_iter=20
)
NO_BUDGET = dict(budget_ms=np.inf)  # results must not depend on the machine's load
SOLVERS = {
    "daqp": dict(qp="daqp"),
    "daqp-always": dict(qp="daqp", daqp=DAQPSettings(unconstrained_check=False)),
    "osqp": dict(qp="osqp", osqp=TIGHT),
}
WIDE = dict(
    bounds="report",
    u_min=(-1e3, -1e3),
    u_max=(1e3, 1e3),
    x_min=(-np.inf,) * 8,
    x_max=(np.inf,) * 8,
)
WIDE_ROTOR = dict(rotor_max=1e3, x_min=(-np.inf,) * 8, x_max=(np.inf,) * 8)
HARD_START = np.r_[0.05, -0.08, 0.6, 0.35, 0.8, -0.5, 2.0, 0.0]  # rotor and soft bounds active


@pytest.fixture(scope="module")
def design():
    task = get_task("2", {"duration": 4.5})  # 3 s: u* itself violates the rotor limits
    _, res = solve_task(task)
    d = design_tracking(res.x, res.u, weights=TrackingWeights.from_task(task), dt=task.dt, pad=20)
    return d, res


@pytest.mark.parametrize("qp", SOLVERS)
def test_unconstrained_mpc_equals_lqr(design, rng, qp):
    d, res = design
    mpc = MPCController(d, MPCSettings(**SOLVERS[qp], **WIDE, **NO_BUDGET))
    lqr = LQRController(d)
    for t in (0, 57, 150, 280, len(res.u) - 1):
        x = res.x[t] + 0.05 * rng.normal(size=8)
        mpc.reset(), lqr.reset()
        np.testing.assert_allclose(mpc(t, x), lqr(t, x), rtol=0, atol=1e-8)
        shortcut = mpc.stats.status[-1] == "solved (unconstrained optimum feasible)"
        assert shortcut == (qp == "daqp")  # else DAQP (or OSQP) itself solved it


@pytest.mark.parametrize("qp", SOLVERS)
def test_mpc_with_inactive_rotor_bounds_equals_lqr(design, rng, qp):
    d, res = design
    mpc = MPCController(d, MPCSettings(**SOLVERS[qp], **WIDE_ROTOR, **NO_BUDGET))
    lqr = LQRController(d)
    for t in (0, 57, 150, 280):
        x = res.x[t] + 0.003 * rng.normal(size=8)
        mpc.reset(), lqr.reset()
        u_lqr = lqr(t, x)
        assert np.all(T_ROTOR @ u_lqr > 0)  # the lower rotor bound is inactive too
        np.testing.assert_allclose(mpc(t, x), u_lqr, rtol=0, atol=1e-8)


@pytest.mark.parametrize("qp", SOLVERS)
@pytest.mark.parametrize("bounds", ["rotor", "report"])
def test_constrained_steps_equal_a_tightly_solved_reference_qp(design, bounds, qp):
    d, res = design
    settings = MPCSettings(bounds=bounds, **SOLVERS[qp], **NO_BUDGET)
    mpc = MPCController(d, settings)
    rotor_max = rotor_limit(d.params)
    active = relaxed = 0
    for t, scale in ((0, 1.0), (60, -0.7), (150, 0.5), (300, 1.2)):
        x = res.x[t] + scale * HARD_START
        mpc.reset()
        u = mpc(t, x)
        e0 = d.error(t, x, np.zeros(2))
        du, slack = reference_plan(d, settings, t, e0, rotor_max=rotor_max)
        sol, _ = mpc.solve_qp(t, e0)
        assert sol.ok
        np.testing.assert_allclose(sol.du, du, rtol=0, atol=1e-6)  # the whole plan
        np.testing.assert_allclose(sol.slack_max, slack.max(), rtol=0, atol=1e-6)
        u_ref, _ = mpc.saturate(d.u_ref[t] + du[0])
        np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-6)
        plan_u = d.u_ref[t : t + settings.horizon] + du
        if bounds == "rotor":
            f = plan_u @ T_ROTOR.T
            active += np.sum((f < 1e-7) | (f > rotor_max - 1e-7))
        else:
            active += np.sum(np.abs(plan_u[:, 1]) > 0.5 - 1e-7)
        active += np.sum(slack > 1e-7)
        relaxed += np.sum(slack > 1e-7)
        assert mpc.stats["failures"] == []
    assert active > 0  # the test compares constrained solutions
    assert relaxed > 0  # and soft bounds relaxed: the slack penalty's weights count


def test_warm_started_daqp_equals_the_reference_along_a_hard_closed_loop(design):
    """Along a closed loop from a corner of the offset box (every bound active at some
    step, soft rows whose norm passes through 0 as the load's swing decouples from the
    thrust), DAQP warm-started from step to step solves every checked constrained QP to
    1e-6 of the tight reference (DAQP's soft rows in plain state units missed by 1e-3 N
    here)."""
    d, res = design
    settings = MPCSettings(**NO_BUDGET)
    mpc = MPCController(d, settings)
    rotor_max = rotor_limit(d.params)
    solved = []
    solve_qp = mpc.solve_qp

    def recording(t, e0):
        sol, wall = solve_qp(t, e0)
        if sol.iterations > 0:  # DAQP was called (not the LQR plan)
            solved.append((t, e0.copy(), sol))
        return sol, wall

    mpc.solve_qp = recording
    x0 = Scenario(perturb={"alpha": 1.0, "theta": 0.4, "vx": 1.5, "vy": 1.5}).initial_state(
        res.x[0]
    )
    run_closed_loop(ModelPlant(dt=d.dt), mpc, x0=x0, x_opt=res.x, u_opt=res.u, steps=200)
    assert len(solved) > 150  # DAQP is called at nearly every step (the rest: LQR plans)
    checked = 0
    for t, e0, sol in (q for q in solved if q[0] % 8 == 0):  # a reference takes ~0.3 s
        ref = reference_plan(d, settings, t, e0, rotor_max=rotor_max, strict=False)
        if ref is None:
            continue
        np.testing.assert_allclose(sol.du, ref[0], rtol=0, atol=1e-6, err_msg=f"step {t}")
        checked += 1
    assert checked >= 18


def test_condensing_recursion_equals_plain_products(design):
    d, _ = design
    p = MPCProblem(d, MPCSettings())
    args = (p.A, p.B, p.S_inv, p.Q, p.R, p.terminal, p.bounded, p.N)
    c = Condenser(*args)
    batched = condense(*args, nt=p.last + 1)
    e0 = np.linspace(-0.3, 0.4, d.ne)
    for t in range(p.last + 1):  # every step by the recursion from t = 0
        c.at(t)
        if t in (0, 1, 37, p.last):
            H, F, G, G0 = condense_plain(*args, t=t)
            scale = np.abs(H).max()
            np.testing.assert_allclose(c.H, H, rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(batched.H[t], H, rtol=0, atol=1e-12 * scale)
            f, ebar = c.linear_terms(e0)
            np.testing.assert_allclose(f, F @ e0, rtol=1e-10, atol=1e-12 * np.abs(F).max())
            np.testing.assert_allclose(ebar.ravel(), G0 @ e0, rtol=1e-12, atol=1e-14)
            Gc = c.Gam[:, p.bounded, :].reshape(G.shape)
            np.testing.assert_allclose(Gc, G, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(batched.G[t], G, rtol=1e-12, atol=1e-14)
    jump = Condenser(*args)  # a jump in t rebuilds from scratch (compiled)
    for t in (p.last, 37, 5):
        jump.at(t)
        H, F, G, G0 = condense_plain(*args, t=t)
        np.testing.assert_allclose(jump.H, H, rtol=0, atol=1e-12 * np.abs(H).max())
        Gj = jump.Gam[:, p.bounded, :].reshape(G.shape)
        np.testing.assert_allclose(Gj, G, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("qp", SOLVERS)
def test_update_equals_a_freshly_built_qp(design, rng, qp):
    d, res = design
    settings = MPCSettings(**SOLVERS[qp], **NO_BUDGET)
    running = MPCController(d, settings)
    for t in range(40):  # many updates with changing A_t, B_t, P_t+N and bounds
        running(t, res.x[t] + 0.02 * rng.normal(size=8))
    t = 40
    e0 = d.error(t, res.x[t] + HARD_START, running.z)
    fresh = make_backend(MPCProblem(d, settings))
    fresh.update(t, e0)
    sol_fresh = fresh.solve()
    sol_running, _ = running.solve_qp(t, e0)
    assert sol_running.ok and sol_fresh.ok
    np.testing.assert_allclose(sol_running.du, sol_fresh.du, rtol=0, atol=1e-9)


def test_input_bounds_are_exact_and_state_bounds_soft(design):
    d, res = design
    mpc = MPCController(d, MPCSettings(bounds="report"))
    x0 = Scenario().initial_state(res.x[0])
    plant = ModelPlant(dt=0.01, rotor_limits=False)  # the report's bounds, unlimited rotors
    cl = run_closed_loop(plant, mpc, x0=x0, x_opt=res.x, u_opt=res.u)
    assert cl.status == "ok" and np.all(np.isfinite(cl.u))
    assert np.all(np.abs(cl.u[:, 0]) <= 10.0) and np.all(np.abs(cl.u[:, 1]) <= 0.5)
    assert np.max(np.abs(cl.u[:, 1])) == pytest.approx(0.5)  # the Fd bound is active


@pytest.mark.parametrize("qp", ["daqp", "osqp"])
def test_applied_input_respects_the_rotor_limits(design, qp):
    d, res = design
    mpc = MPCController(d, MPCSettings(qp=qp))
    assert mpc.rotor_max == pytest.approx(rotor_limit(d.params))
    assert rotor_limit(d.params) == pytest.approx((0.028 + 0.04) * 9.81)
    x0 = res.x[0] + HARD_START
    cl = run_closed_loop(ModelPlant(dt=0.01), mpc, x0=x0, x_opt=res.x, u_opt=res.u, steps=100)
    f = cl.u @ T_ROTOR.T
    assert cl.status == "ok"
    assert f.min() >= -1e-12 and f.max() <= mpc.rotor_max + 1e-12
    assert np.sum(np.isclose(f, mpc.rotor_max) | np.isclose(f, 0, atol=1e-9)) > 0  # saturated


@pytest.mark.parametrize(
    "settings, status",
    [
        (MPCSettings(qp="osqp", osqp=OSQPSettings(max_iter=1), **NO_BUDGET), "maximum iter"),
        (MPCSettings(qp="daqp", daqp=DAQPSettings(iter_limit=1), **NO_BUDGET), "iteration limit"),
    ],
)
def test_failed_qp_is_reported_and_falls_back(design, settings, status):
    d, res = design
    mpc = MPCController(d, settings)
    x0 = res.x[0] + HARD_START
    cl = run_closed_loop(ModelPlant(dt=0.01), mpc, x0=x0, x_opt=res.x, u_opt=res.u, steps=50)
    st = cl.controller_stats
    assert st["failures"] and st["failures"][0][1].startswith(status)
    assert st["fallbacks"] == len(st["failures"])
    f = cl.u @ T_ROTOR.T
    assert np.all(np.isfinite(cl.u)) and f.min() >= -1e-12 and f.max() <= mpc.rotor_max + 1e-12


def test_a_qp_over_budget_is_not_used(design):
    """Budget 1 ns: every QP overruns; the first step is the LQR law saturated in rotor
    space, and so is every later one (no plan ever arrives in time)."""
    d, res = design
    mpc = MPCController(d, MPCSettings(budget_ms=1e-6))
    x0 = res.x[0] + HARD_START
    cl = run_closed_loop(ModelPlant(dt=0.01), mpc, x0=x0, x_opt=res.x, u_opt=res.u, steps=30)
    st = mpc.stats
    assert st.budget_overruns == st.fallbacks == 30
    assert all(status == "time limit" for _, status in st.failures)  # DAQP's own limit
    u_lqr, _ = mpc.saturate(d.u_ref[0] + d.K[0] @ d.error(0, cl.x[0], np.zeros(2)))
    np.testing.assert_allclose(cl.u[0], u_lqr, rtol=0, atol=1e-12)
    assert np.max(cl.u @ T_ROTOR.T) == pytest.approx(mpc.rotor_max)  # saturated by the law


def test_fallback_applies_the_previous_plan_shifted(design):
    """Solve one QP in time, then nothing in time: the next steps apply its plan."""
    d, res = design
    ok = MPCController(d, MPCSettings(**NO_BUDGET))
    x0 = res.x[0] + 0.3 * HARD_START
    u0 = ok(0, x0)
    sol, _ = ok.solve_qp(0, d.error(0, x0, np.zeros(2)))
    late = MPCController(d, MPCSettings(**NO_BUDGET))
    assert np.allclose(late(0, x0), u0)
    object.__setattr__(late, "budget_ms", 1e-6)  # from now on every QP is late
    for t in (1, 2, 5):
        u = late(t, res.x[t])
        expected, _ = late.saturate(d.u_ref[t] + sol.du[t])
        np.testing.assert_allclose(u, expected, rtol=0, atol=1e-9)
    assert late.stats.fallbacks == 3 and late.stats.budget_overruns == 3


def test_deadline_misses_count_calls_longer_than_the_period():
    """A design with a 10 us period: every call (tens of us) misses its deadline."""
    x, u = hover(0.0, 0.0)
    dt = 1e-5
    X, U = np.repeat(x[None], 41, 0), np.repeat(u[None], 40, 0)
    w = TrackingWeights(Q=(1,) * 8, R=(1, 1), QT=(1,) * 8)
    d = design_tracking(X, U, weights=w, dt=dt, pad=5)
    mpc = MPCController(d, MPCSettings(horizon=5, budget_ms=np.inf))
    for t in range(10):
        mpc(t, x)
    st = dict(mpc.stats)  # a mapping, as ClosedLoop stores it
    assert st["period_ms"] == pytest.approx(0.01)
    assert st["deadline_misses"] == 10 and st["budget_overruns"] == 0
    assert len(st["call_time_ms"]) == 10 and min(st["call_time_ms"]) > 0.01


def test_report_weights_are_selectable(design):
    d, _ = design
    p = MPCProblem(d, MPCSettings(weights="report"))
    np.testing.assert_array_equal(np.diag(p.Q)[:8], 1.0)
    np.testing.assert_array_equal(p.R, 0.5 * np.eye(2))
    np.testing.assert_array_equal(p.terminal[0][:8, :8], 10 * np.eye(8))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon": 0}, "horizon"),
        ({"u_min": (1, 1), "u_max": (0, 0)}, "below"),
        ({"weights": "mine"}, "weights must be"),
        ({"x_min": (0,) * 7}, "x_min must be 8"),
        ({"bounds": "box"}, "bounds must be one of"),
        ({"rotor_max": -1.0}, "rotor_max must be a positive"),
        ({"qp": "gurobi"}, "qp must be one of"),
        ({"budget_ms": 0}, "budget_ms must be a positive"),
    ],
)
def test_mpc_settings_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        MPCSettings(**kwargs)


@pytest.mark.integration
@pytest.mark.parametrize("qp", ["daqp", "osqp"])
@pytest.mark.parametrize("perturb", [{"theta": 0.1}, {"alpha": 0.3, "theta": 0.25}])
def test_perturbed_starts_complete_in_mujoco(perturb, qp):
    """The report's MPC went infeasible (NaN) from these starts. (OSQP without a budget:
    its tails overrun the default 5 ms, the fallbacks then cost a few mm of state bound;
    the benchmark counts them.)"""
    task = get_task("2")
    _, res = solve_task(task)
    d = design_tracking(res.x, res.u, weights=TrackingWeights.from_task(task), dt=task.dt, pad=20)
    x0 = Scenario(perturb=perturb).initial_state(res.x[0])
    budget = {} if qp == "daqp" else NO_BUDGET
    mpc = MPCController(d, MPCSettings(qp=qp, **budget))
    cl = run_closed_loop(MujocoPlant(dt=task.dt), mpc, x0=x0, x_opt=res.x, u_opt=res.u)
    assert cl.status == "ok" and np.all(np.isfinite(cl.x)) and np.all(np.isfinite(cl.u))
    f = cl.u @ T_ROTOR.T
    assert f.min() >= -1e-12 and f.max() <= mpc.rotor_max + 1e-12
    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    assert pos[cl.t >= 5.0].max() < 5e-3 and pos[-1] < 5e-3
    lo = np.array([-0.1, -0.1, -0.5, -0.5])
    hi = np.array([2.1, 1.1, 0.5, 0.5])
    assert np.max(np.maximum(lo - cl.x[:, :4], cl.x[:, :4] - hi)) <= 1e-3


def test_solve_time_plot_is_written(design, tmp_path):
    from quadmj.mpc.plots import plot_solve_times

    d, res = design
    runs = {}
    for qp in ("daqp", "osqp"):
        mpc = MPCController(d, MPCSettings(qp=qp))
        run_closed_loop(ModelPlant(dt=0.01), mpc, x0=res.x[0], x_opt=res.x, u_opt=res.u, steps=40)
        runs[qp] = mpc.stats
    path = plot_solve_times(tmp_path / "solve_times.png", runs, dt=d.dt)
    assert path.stat().st_size > 10_000
    with pytest.raises(InputError, match="no MPC timing"):
        plot_solve_times(tmp_path / "x.png", {"lqr": {}}, dt=d.dt)


def test_rti_on_the_optimal_trajectory_is_the_standard_qp(design):
    """Without a previous plan the RTI point is the optimal trajectory: the same QP."""
    d, res = design
    std = MPCController(d, MPCSettings(**NO_BUDGET))
    rti = MPCController(d, MPCSettings(relinearize=True, **NO_BUDGET))
    t = 60
    e0 = d.error(t, res.x[t] + HARD_START, np.zeros(2))
    a, _ = std.solve_qp(t, e0)
    b, _ = rti.solve_qp(t, e0)
    assert a.ok and b.ok
    np.testing.assert_allclose(b.du, a.du, rtol=0, atol=1e-9)
    # the next step linearizes about this plan, shifted by one stage
    eb, dub = rti.backend.linearization(t + 1)
    np.testing.assert_allclose(dub[:-1], b.du[1:], rtol=0, atol=1e-12)
    assert np.abs(eb).max() > 0.01


def test_rti_closed_loop_respects_the_rotor_limits(design):
    d, res = design
    mpc = MPCController(d, MPCSettings(relinearize=True, **NO_BUDGET))
    x0 = res.x[0] + np.r_[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # |alpha0| = 1 rad
    cl = run_closed_loop(ModelPlant(dt=0.01), mpc, x0=x0, x_opt=res.x, u_opt=res.u, steps=150)
    f = cl.u @ T_ROTOR.T
    assert cl.status == "ok" and mpc.stats.failures == []
    assert f.min() >= -1e-12 and f.max() <= mpc.rotor_max + 1e-12
    assert abs(cl.x[-1, 2] - cl.x_opt[-1, 2]) < 0.3  # the load swings back


def test_the_references_active_set_solve_is_certified():
    """The reference's fallback where OSQP's polish fails: the KKT solve on the active set
    its duals name is kept only if it is a KKT point (min 1/2 |x|^2 - x1 - x2 with
    -1 <= x1 <= 0.5: x = (0.5, 1), the upper bound active)."""
    from mpc_reference import _kkt_solution

    H, g = np.eye(2), np.array([-1.0, -1.0])
    A, lo, hi = np.array([[1.0, 0.0]]), np.array([-1.0]), np.array([0.5])
    fallback = np.array([0.49, 0.99])
    x = _kkt_solution(H, g, A, lo, hi, np.array([0.5]), fallback)
    np.testing.assert_allclose(x, [0.5, 1.0], rtol=0, atol=1e-15)
    # duals naming the lower bound: x = (-1, 1) is feasible but not optimal (its
    # multiplier has the wrong sign): the ADMM point is kept
    assert _kkt_solution(H, g, A, lo, hi, np.array([-0.5]), fallback) is fallback
    # no active bound named: the unconstrained optimum (1, 1) is infeasible: kept too
    assert _kkt_solution(H, g, A, lo, hi, np.array([0.0]), fallback) is fallback
