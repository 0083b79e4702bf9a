"""The report's three problems on their full horizons reach the known optimal costs."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.runs import solve_task
from quadmj.tasks import get_task

# Optimal costs checked by an independent NLP solver (../shared/notes/report-notes.md).
OPTIMA = {"1": 4961.8912, "2": 147.5404, "doubles": 294.9479}


@pytest.mark.integration
@pytest.mark.parametrize("name", list(OPTIMA))
def test_report_optimum(name):
    problem, res = solve_task(get_task(name))
    assert res.converged, res.message
    assert res.cost == pytest.approx(OPTIMA[name], rel=1e-6)
    # x* satisfies the discrete dynamics
    X = problem.model.rollout(problem.x0, res.u)
    assert np.max(np.abs(X - res.x)) <= 1e-10
    assert res.x.shape == (problem.task.TT, 8) and res.u.shape == (problem.task.TT - 1, 2)


@pytest.mark.integration
def test_report_line_search_and_exact_newton_reach_the_same_optimum():
    _, reg = solve_task(get_task("1"))
    _, rep = solve_task(get_task("1", {"armijo": "report"}))
    _, ex = solve_task(get_task("1", {"newton.method": "exact"}))
    for res in (rep, ex):
        assert res.converged
        assert res.cost == pytest.approx(reg.cost, rel=1e-9)
    assert ex.iterations < reg.iterations  # curvature pays off on the step task


@pytest.mark.integration
def test_quasi_static_initial_guess_converges_to_the_same_optimum():
    _, hov = solve_task(get_task("2"))
    problem, qs = solve_task(get_task("2", {"guess": "quasistatic"}))
    assert qs.converged and qs.cost == pytest.approx(hov.cost, rel=1e-8)
    J0_qs = qs.cost_history[0]
    assert J0_qs < hov.cost_history[0] / 10  # a far better start than hovering in place
