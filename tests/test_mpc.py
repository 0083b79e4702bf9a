"""OSQP MPC: equivalence with LQR, update == rebuild, bounds, failures, perturbed starts."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.errors import InputError
from quadmj.mpc import MPCController, MPCSettings, OSQPSettings
from quadmj.runs import solve_task
from quadmj.sim import ModelPlant, MujocoPlant, Scenario, run_closed_loop
from quadmj.tasks import get_task
from quadmj.tracking import LQRController, TrackingWeights, design_tracking

TIGHT = OSQPSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=200_000, polishing=True)
WIDE = dict(u_min=(-1e3, -1e3), u_max=(1e3, 1e3), x_min=(-np.inf,) * 8, x_max=(np.inf,) * 8)


@pytest.fixture(scope="module")
def design():
    task = get_task("2", {"duration": 3.0})
    _, res = solve_task(task)
    d = design_tracking(res.x, res.u, weights=TrackingWeights.from_task(task), dt=task.dt, pad=20)
    return d, res


def test_unconstrained_mpc_equals_lqr(design, rng):
    d, res = design
    mpc = MPCController(d, MPCSettings(osqp=TIGHT, **WIDE))
    lqr = LQRController(d)
    for t in (0, 57, 150, 280, len(res.u) - 1):
        x = res.x[t] + 0.05 * rng.normal(size=8)
        mpc.reset(), lqr.reset()
        np.testing.assert_allclose(mpc(t, x), lqr(t, x), rtol=1e-6, atol=1e-7)


def test_update_equals_a_freshly_built_qp(design, rng):
    d, res = design
    settings = MPCSettings(osqp=TIGHT)
    running = MPCController(d, settings)
    for t in range(40):  # many updates with changing A_t, B_t, P_t+N and bounds
        running(t, res.x[t] + 0.02 * rng.normal(size=8))
    t = 40
    e0 = d.error(t, res.x[t] + np.r_[0.05, -0.08, 0.3, 0.25, 0, 0, 0, 0], running.z)
    fresh = MPCController(d, settings)
    fresh.z = running.z.copy()
    sol_running = running.solve_qp(t, e0)
    sol_fresh = fresh.solve_qp(t, e0)
    assert sol_running.info.status == sol_fresh.info.status == "solved"
    np.testing.assert_allclose(sol_running.x, sol_fresh.x, rtol=1e-6, atol=1e-7)
    # and the fresh matrices are the ones the running solver holds
    np.testing.assert_array_equal(running._Ax, fresh._Ax)
    np.testing.assert_array_equal(running._Px, fresh._Px)


def test_input_bounds_are_exact_and_state_bounds_soft(design):
    d, res = design
    mpc = MPCController(d, MPCSettings())
    x0 = Scenario().initial_state(res.x[0])
    plant = ModelPlant(dt=0.01, rotor_limits=False)  # the report's bounds, unlimited rotors
    cl = run_closed_loop(plant, mpc, x0=x0, x_opt=res.x, u_opt=res.u)
    assert cl.status == "ok" and np.all(np.isfinite(cl.u))
    assert np.all(np.abs(cl.u[:, 0]) <= 10.0) and np.all(np.abs(cl.u[:, 1]) <= 0.5)
    assert np.max(np.abs(cl.u[:, 1])) == pytest.approx(0.5)  # the Fd bound is active


def test_failed_qp_is_reported_and_falls_back(design):
    d, res = design
    mpc = MPCController(d, MPCSettings(osqp=OSQPSettings(max_iter=1)))
    x0 = Scenario().initial_state(res.x[0])
    cl = run_closed_loop(ModelPlant(dt=0.01), mpc, x0=x0, x_opt=res.x, u_opt=res.u, steps=50)
    st = cl.controller_stats
    assert st["failures"] and st["failures"][0][1] == "maximum iterations reached"
    assert st["fallbacks"] == len(st["failures"])
    assert np.all(np.isfinite(cl.u)) and np.all(np.abs(cl.u[:, 1]) <= 0.5)


def test_report_weights_are_selectable(design):
    d, res = design
    mpc = MPCController(d, MPCSettings(weights="report"))
    Q, R, term = mpc._weights()
    np.testing.assert_array_equal(np.diag(Q)[:8], 1.0)
    np.testing.assert_array_equal(R, 0.5 * np.eye(2))
    np.testing.assert_array_equal(term[0][:8, :8], 10 * np.eye(8))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon": 0}, "horizon"),
        ({"u_min": (1, 1), "u_max": (0, 0)}, "below"),
        ({"weights": "mine"}, "weights must be"),
        ({"x_min": (0,) * 7}, "x_min must be 8"),
    ],
)
def test_mpc_settings_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        MPCSettings(**kwargs)


@pytest.mark.integration
@pytest.mark.parametrize("perturb", [{"theta": 0.1}, {"alpha": 0.3, "theta": 0.25}])
def test_perturbed_starts_complete_in_mujoco(perturb):
    """The report's MPC went infeasible (NaN) from these starts."""
    task = get_task("2")
    _, res = solve_task(task)
    d = design_tracking(res.x, res.u, weights=TrackingWeights.from_task(task), dt=task.dt, pad=20)
    x0 = Scenario(perturb=perturb).initial_state(res.x[0])
    cl = run_closed_loop(MujocoPlant(dt=task.dt), MPCController(d), x0=x0, x_opt=res.x, u_opt=res.u)
    assert cl.status == "ok" and np.all(np.isfinite(cl.x)) and np.all(np.isfinite(cl.u))
    assert np.all(np.abs(cl.u[:, 0]) <= 10.0) and np.all(np.abs(cl.u[:, 1]) <= 0.5)
    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    assert pos[cl.t >= 5.0].max() < 5e-3 and pos[-1] < 5e-3
    lo = np.array([-0.1, -0.1, -0.5, -0.5])
    hi = np.array([2.1, 1.1, 0.5, 0.5])
    assert np.max(np.maximum(lo - cl.x[:, :4], cl.x[:, :4] - hi)) <= 1e-3
