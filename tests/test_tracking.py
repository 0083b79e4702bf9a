"""TV-LQR tracking design and its closed loop."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from quadmj.errors import InputError
from quadmj.runs import solve_task
from quadmj.sim import ModelPlant, MujocoPlant, Scenario, run_closed_loop
from quadmj.tasks import get_task
from quadmj.tracking import LQRController, TrackingWeights, design_tracking
from quadmj.variants import Mismatch


@pytest.fixture(scope="module")
def task2():
    task = get_task("2")
    _, res = solve_task(task)
    return task, res


@pytest.fixture(scope="module")
def short():
    task = get_task("2", {"duration": 4.0})
    _, res = solve_task(task)
    return task, res


def _design(task, res, *, report=False, **kw):
    """The default tracking design, or (report=True) the report's: the Newton weights."""
    weights = TrackingWeights.report(task) if report else TrackingWeights.from_task(task)
    return design_tracking(res.x, res.u, weights=weights, dt=task.dt, **kw)


def test_report_lqr_gains_are_newtons_gains_at_the_optimum(short):
    """Same Riccati code, same weights, same linearization: the report's TV-LQR is the
    feedback of the last Newton direction."""
    task, res = short
    d = _design(task, res, report=True, integral=False, terminal="QT")
    np.testing.assert_allclose(d.K, res.K, rtol=1e-10, atol=1e-12)


def test_dare_terminal_holds_the_stationary_gain(short):
    task, res = short
    d = _design(task, res, integral=True, pad=20)
    A, B = d.A[-1], d.B[-1]
    P = scipy.linalg.solve_discrete_are(A, B, d.Q, d.R)
    np.testing.assert_allclose(d.P[-1], P, rtol=1e-9, atol=1e-9 * np.abs(P).max())
    K = -np.linalg.solve(d.R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(d.K[-1], K, rtol=1e-8, atol=1e-10)
    assert d.ne == 10 and d.x_ref.shape == (len(res.x) + 20, 8) and d.steps == len(res.u) + 20


def test_unperturbed_loop_on_the_design_model_stays_on_the_optimum(short):
    task, res = short
    d = _design(task, res)
    cl = run_closed_loop(
        ModelPlant(dt=task.dt), LQRController(d), x0=res.x[0], x_opt=res.x, u_opt=res.u
    )
    assert np.max(np.abs(cl.error)) <= 1e-12
    np.testing.assert_allclose(cl.u, res.u, atol=1e-12)


def test_report_lqr_recovery_matches_the_report(task2):
    """Plain TV-LQR, the report's weights and terminal QT, alpha0 = 0.3, theta0 = 0.25:
    the report shows a max state error of ~0.32 at 1 s, 0.032 at 3 s, 0.0023 at 5 s. The
    report's plant: unlimited rotors (rotor_limits=False), its weights."""
    task, res = task2
    d = _design(task, res, report=True, integral=False, terminal="QT")
    x0 = Scenario().initial_state(res.x[0])
    plant = ModelPlant(dt=task.dt, rotor_limits=False)
    cl = run_closed_loop(plant, LQRController(d), x0=x0, x_opt=res.x, u_opt=res.u)
    worst = np.max(np.abs(cl.error), axis=1)
    assert 0.2 < worst[100] < 0.4
    assert 0.015 < worst[300] < 0.05
    assert 0.001 < worst[500] < 0.004


@pytest.mark.integration
def test_default_lqr_recovers_in_mujoco(task2):
    task, res = task2
    d = _design(task, res)
    x0 = Scenario().initial_state(res.x[0])
    cl = run_closed_loop(MujocoPlant(dt=task.dt), LQRController(d), x0=x0, x_opt=res.x, u_opt=res.u)
    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    assert cl.status == "ok"
    assert pos[cl.t >= 5.0].max() < 5e-3 and pos[-1] < 5e-3


@pytest.mark.integration
@pytest.mark.parametrize("mismatch", [Mismatch(load_mass=1.3), Mismatch(link_length=1.2)])
def test_default_lqr_tracks_a_mismatched_plant(task2, mismatch):
    task, res = task2
    d = _design(task, res)
    x0 = Scenario().initial_state(res.x[0])
    cl = run_closed_loop(
        MujocoPlant(dt=task.dt, mismatch=mismatch),
        LQRController(d),
        x0=x0,
        x_opt=res.x,
        u_opt=res.u,
    )
    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    assert pos[cl.t >= 5.0].max() < 0.02


@pytest.mark.integration
def test_plain_lqr_leaves_the_altitude_offset_under_a_heavier_load(task2):
    """Without integral action a 30 % heavier load sags by ~2.1 cm (the hover
    linearization's prediction, with the report's weights and unlimited rotors): the
    degradation is there, and integral action removes it."""
    task, res = task2
    x0 = Scenario().initial_state(res.x[0])
    plant = MujocoPlant(dt=task.dt, mismatch=Mismatch(load_mass=1.3), rotor_limits=False)
    plain_design = _design(task, res, report=True, integral=False)
    plain = run_closed_loop(plant, LQRController(plain_design), x0=x0, x_opt=res.x, u_opt=res.u)
    assert -0.03 < plain.error[-1, 1] < -0.015
    integral = run_closed_loop(
        plant, LQRController(_design(task, res, report=True)), x0=x0, x_opt=res.x, u_opt=res.u
    )
    assert abs(integral.error[-1, 1]) < 1e-3


def test_design_validation(short):
    task, res = short
    with pytest.raises(InputError, match="x_opt must be"):
        design_tracking(res.x[:-2], res.u, weights=TrackingWeights.from_task(task), dt=0.01)
    with pytest.raises(InputError, match="terminal must be"):
        _design(task, res, terminal="zero")
    with pytest.raises(InputError, match="R must be > 0"):
        TrackingWeights(Q=(1,) * 8, R=(0, 1), QT=(1,) * 8)
