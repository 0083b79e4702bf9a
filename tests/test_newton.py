"""The Newton method: LQ exactness, gradients, statuses, options."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj import lqr
from quadmj.cost import TrackingCost
from quadmj.discrete import EulerQuadrotor, LinearModel
from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.newton import NewtonOptions, Status, solve
from quadmj.reference import build_reference
from quadmj.tasks import get_task


def _small_problem(TT=60, dt=0.05):
    x0, u0 = hover(0, 0)
    x1, u1 = hover(0.5, 0.3)
    ref = build_reference("smooth", x0, u0, x1, u1, TT=TT, dt=dt)
    cost = TrackingCost(
        [20, 45, 5, 5, 4, 5, 20, 4], [1, 2], [15, 30, 2, 2, 4, 4, 8, 2], ref.x, ref.u
    )
    return EulerQuadrotor(dt=dt), cost, ref.x[0], np.tile(u0, (TT - 1, 1))


def test_linear_quadratic_problem_converges_in_one_step(rng):
    n, m, TT = 4, 2, 40
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = 0.1 * rng.normal(size=(n, m))
    c = 0.01 * rng.normal(size=n)
    lin = LinearModel(A, B, c)
    x_ref = rng.normal(size=(TT, n))
    u_ref = rng.normal(size=(TT - 1, m))
    cost = TrackingCost(np.diag([1.0, 2, 3, 4]), np.diag([0.5, 0.1]), 10 * np.eye(n), x_ref, u_ref)
    x0 = rng.normal(size=n)
    res = solve(lin, cost, x0, np.zeros((TT - 1, m)))
    assert res.status is Status.CONVERGED
    assert res.iterations == 1 and res.log[0].step == 1.0
    # the LQ optimum from the Riccati pass around the zero trajectory, done by hand
    X0 = lin.rollout(x0, np.zeros((TT - 1, m)))
    q, r, qT = cost.gradients(X0, np.zeros((TT - 1, m)))
    As, Bs = lin.linearize(X0, np.zeros((TT - 1, m)))
    ric = lqr.riccati(As, Bs, cost.Q, cost.R, cost.QT, q=q, r=r, qT=qT)
    dX, dU = lqr.forward(As, Bs, ric.K, ric.sigma, np.zeros(n))
    np.testing.assert_allclose(res.u, dU, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(res.x, X0 + dX, rtol=1e-9, atol=1e-11)


def test_costate_gradient_equals_finite_differences_of_the_cost(rng):
    mdl, cost, x0, U = _small_problem(TT=25)
    U = U + 0.05 * rng.normal(size=U.shape)
    X = mdl.rollout(x0, U)
    A, B = mdl.linearize(X, U)
    q, r, qT = cost.gradients(X, U)
    lam = lqr.costates(A, q, qT)
    grad = r + np.einsum("tij,ti->tj", B, lam[1:])
    J = lambda U: cost.value(mdl.rollout(x0, U), U)  # noqa: E731
    fd = np.zeros_like(U)
    h = 1e-6
    for idx in np.ndindex(U.shape):
        dU = np.zeros_like(U)
        dU[idx] = h
        fd[idx] = (J(U + dU) - J(U - dU)) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_newton_result_is_a_feasible_trajectory_and_logs_everything():
    mdl, cost, x0, U0 = _small_problem()
    res = solve(mdl, cost, x0, U0, NewtonOptions(store_iterates=(0, 1), armijo_samples=5))
    assert res.converged, res.message
    np.testing.assert_allclose(mdl.rollout(x0, res.u), res.x, atol=1e-12)
    assert res.cost == pytest.approx(cost.value(res.x, res.u))
    costs = res.cost_history
    assert len(costs) == res.iterations + 1 and np.all(np.diff(costs) < 0)
    assert all(it.dJ < 0 for it in res.log)
    assert {0, 1} <= set(res.iterates)
    np.testing.assert_array_equal(res.iterates[0][1], U0)
    first = res.armijo_profiles[0]
    assert first.k == 0 and first.costs[0] == pytest.approx(first.cost)
    assert len(res.log[0].trials) >= 1 and res.log[0].trials[-1][0] == res.log[0].step


def test_exact_newton_reaches_the_same_optimum():
    mdl, cost, x0, U0 = _small_problem()
    reg = solve(mdl, cost, x0, U0)
    ex = solve(mdl, cost, x0, U0, NewtonOptions(method="exact"))
    assert ex.converged and reg.converged
    assert ex.cost == pytest.approx(reg.cost, rel=1e-9)
    assert ex.log[-1].curvature == 1.0  # exact Newton at the end


def test_max_iterations_status_returns_the_newest_iterate():
    mdl, cost, x0, U0 = _small_problem()
    res = solve(mdl, cost, x0, U0, NewtonOptions(max_iterations=1))
    assert res.status is Status.MAX_ITERATIONS and res.iterations == 1
    assert res.cost < cost.value(mdl.rollout(x0, U0), U0)
    assert res.cost == pytest.approx(res.log[0].trials[-1][1])  # the step taken, not iterate 0


def test_line_search_failure_is_a_status():
    mdl, cost, x0, U0 = _small_problem()
    res = solve(mdl, cost, x0, U0, NewtonOptions(gamma0=1e6, max_trials=2))
    assert res.status is Status.LINE_SEARCH_FAILED
    assert "Armijo" in res.message and np.isfinite(res.cost)
    np.testing.assert_array_equal(res.u, U0)


def test_non_finite_values_give_diverged_not_an_exception():
    mdl, cost, x0, U0 = _small_problem()
    res = solve(mdl, cost, x0, U0 * 1e300)
    assert res.status is Status.DIVERGED and "not finite" in res.message
    # a non-finite trial step is never accepted
    res = solve(mdl, cost, x0, U0, NewtonOptions(gamma0=1e200, armijo_beta=1e-100, max_trials=3))
    assert np.isinf(res.log[0].trials[0][1]) and np.all(np.isfinite(res.x))


def test_bad_arguments():
    mdl, cost, x0, U0 = _small_problem()
    with pytest.raises(InputError, match=r"x0 must be \[8\] and U0 \[59, 2\]"):
        solve(mdl, cost, x0, U0[:-1])
    with pytest.raises(InputError, match="armijo_c must be in"):
        NewtonOptions(armijo_c=1.5)
    with pytest.raises(InputError, match="method must be one of"):
        NewtonOptions(method="quasi")


def test_report_line_search_preset():
    opts = NewtonOptions.report()
    assert (opts.armijo_c, opts.armijo_beta, opts.gamma0, opts.max_trials) == (0.5, 0.7, 1.0, 20)
    assert get_task("2", {"armijo": "report"}).newton.armijo_c == 0.5


def test_both_models_are_discrete_models_and_the_steps_work_alone():
    from quadmj.discrete import DiscreteModel
    from quadmj.newton import _Workspace, armijo_search, descent_direction

    mdl, cost, x0, U0 = _small_problem(TT=30)
    lin = LinearModel(np.eye(8), 0.01 * np.ones((8, 2)))
    assert isinstance(mdl, DiscreteModel) and isinstance(lin, DiscreteModel)
    X = mdl.rollout(x0, U0)
    J = cost.value(X, U0)
    d = descent_direction(
        mdl, cost, X, U0, method="regularized", workspace=_Workspace(29, 8, 2, cost)
    )
    assert not d.failure and d.dJ < 0
    step = armijo_search(mdl, cost, X, U0, J, d, NewtonOptions())
    assert step.gamma > 0 and step.cost <= J + 1e-4 * step.gamma * d.dJ
    assert step.trials[-1] == (step.gamma, step.cost)


def test_checks_and_names_import_without_numba():
    import subprocess
    import sys

    code = (
        "import sys; from quadmj.checks import NX, NU, STATE_NAMES; import quadmj.plots; "
        "assert 'numba' not in sys.modules and 'mujoco' not in sys.modules; print(NX, NU)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["8", "2"]
