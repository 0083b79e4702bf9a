"""The quadrotor's fused Newton kernels against the separate steps they replace, and the
generated straight-line Riccati pass against the loop form."""

from __future__ import annotations

import pathlib
import threading

import numpy as np
import pytest

from quadmj import lqr, riccati_gen
from quadmj import model as qm
from quadmj.discrete import EulerQuadrotor
from quadmj.equilibria import hover
from quadmj.newton import NewtonOptions, _Workspace, armijo_search, descent_direction, solve
from quadmj.riccati_quadrotor import riccati_values_into
from quadmj.tasks import get_task


class Separate:
    """The quadrotor without its fused kernels: Newton takes the separate steps."""

    def __init__(self, inner: EulerQuadrotor) -> None:
        self.inner = inner
        self.nx, self.nu, self.structure = inner.nx, inner.nu, inner.structure
        self.riccati_into = inner.riccati_into

    def rollout(self, x0, U):
        return self.inner.rollout(x0, U)

    def closed_loop(self, X, U, K, sigma, gamma):
        return self.inner.closed_loop(X, U, K, sigma, gamma)

    def linearize(self, X, U):
        return self.inner.linearize(X, U)

    def second_order(self, X, U, lam):
        return self.inner.second_order(X, U, lam)


def _rel(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / max(np.max(np.abs(b)), 1e-300))


def test_generated_riccati_module_is_up_to_date():
    path = pathlib.Path(riccati_gen.__file__).with_name("riccati_quadrotor.py")
    assert path.read_text() == riccati_gen.quadrotor_source(), "python -m quadmj.riccati_gen"


def _structured_lq(rng, T: int):
    """Random A = I + D, B with the quadrotor's nonzeros, and random weights."""
    st = EulerQuadrotor.structure
    A = np.repeat(np.eye(8)[None], T, 0)
    A[:, st.dk, st.dj] = 0.05 * rng.standard_normal((T, len(st.dk)))
    B = np.zeros((T, 8, 2))
    B[:, st.bk, st.bj] = 0.05 * rng.standard_normal((T, len(st.bk)))
    M = rng.standard_normal((8, 8))
    Q = M @ M.T / 8 + np.eye(8)
    R = np.array([[1.0, 0.2], [0.2, 0.5]])
    S = 0.1 * rng.standard_normal((2, 8))
    q, r = rng.standard_normal((T, 8)), rng.standard_normal((T, 2))
    QT, qT = 2 * Q, rng.standard_normal(8)
    return st, A, B, Q, R, S, q, r, QT, qT


def _generated(st, A, B, Q, R, S, q, r, QT, qT, out) -> int:
    Dv = np.ascontiguousarray(A[:, st.dk, st.dj])
    Bv = np.ascontiguousarray(B[:, st.bk, st.bj])
    return riccati_values_into(Dv, Bv, Q, R, S, q, r, QT, qT, *out)


def test_generated_pass_is_bit_identical_to_the_loop_form(rng):
    T = 200
    st, A, B, Q, R, S, q, r, QT, qT = _structured_lq(rng, T)
    loop = [np.empty((T, 2, 8)), np.empty((T, 2)), np.empty((T + 1, 8, 8)), np.empty((T + 1, 8))]
    assert lqr.riccati_into_8x2(A, B, *st, Q[None], R[None], S[None], q, r, QT, qT, *loop) == -1
    gen = [np.empty_like(a) for a in loop]
    assert _generated(st, A, B, Q, R, S, q, r, QT, qT, gen) == -1
    for a, b in zip(gen, loop):
        np.testing.assert_array_equal(a, b)
    law = [np.empty((T, 2, 8)), np.empty((T, 2)), np.empty((0, 8, 8)), np.empty((0, 8))]
    assert _generated(st, A, B, Q, R, S, q, r, QT, qT, law) == -1  # without P, p
    np.testing.assert_array_equal(law[0], loop[0])
    np.testing.assert_array_equal(law[1], loop[1])
    # the model's own pass takes the generated one for constant weights
    mine = [np.empty_like(a) for a in loop]
    EulerQuadrotor.riccati_into(A, B, Q[None], R[None], S[None], q, r, QT, qT, *mine)
    for a, b in zip(mine, loop):
        np.testing.assert_array_equal(a, b)


def test_generated_pass_reports_the_same_failing_stage(rng):
    T = 40
    st, A, B, Q, R, S, q, r, QT, qT = _structured_lq(rng, T)
    R = np.diag([1.0, -1e-3])  # H indefinite once the cost-to-go is small...
    QT = np.zeros((8, 8))  # ...as it is at the end
    loop = [np.empty((T, 2, 8)), np.empty((T, 2)), np.empty((T + 1, 8, 8)), np.empty((T + 1, 8))]
    failed = lqr.riccati_into_8x2(A, B, *st, Q[None], R[None], S[None], q, r, QT, qT, *loop)
    assert failed == T - 1
    assert _generated(st, A, B, Q, R, S, q, r, QT, qT, [np.empty_like(a) for a in loop]) == failed


def test_the_quadrotors_riccati_stays_symmetric_psd_over_1e5_steps():
    x, u = hover()
    x[2], x[3] = 0.2, -0.1
    A, B = qm.jacobians(x, u, dt=1e-3)
    T = 100_000
    A, B = np.repeat(A[None], T, 0), np.repeat(B[None], T, 0)
    Q, R = np.diag([100, 100, 100, 100, 10, 10, 10, 10.0]), np.diag([0.01, 0.01])
    out = [np.empty((T, 2, 8)), np.empty((T, 2)), np.empty((T + 1, 8, 8)), np.empty((T + 1, 8))]
    zq, zr = np.zeros((T, 8)), np.zeros((T, 2))
    failed = EulerQuadrotor.riccati_into(
        A, B, Q[None], R[None], np.zeros((1, 2, 8)), zq, zr, np.eye(8), np.zeros(8), *out
    )
    assert failed == -1 and np.all(np.isfinite(out[2]))
    for t in (0, 1000, 50_000, T - 1):
        P = out[2][t]
        np.testing.assert_array_equal(P, P.T)
        w = np.linalg.eigvalsh(P)
        assert w[0] >= -1e-10 * w[-1]


@pytest.fixture(scope="module")
def task2():
    task = get_task("2")
    return task, task.problem()


def _first_direction(p, *, fused: bool):
    """The initial rollout X and the direction there (fused kernels or separate steps)."""
    X = p.model.rollout(p.x0, p.U0)
    ws = _Workspace(len(p.U0), 8, 2, p.cost, p.model if fused else None)
    return X, descent_direction(p.model, p.cost, X, p.U0, method="regularized", workspace=ws)


def test_fused_direction_equals_the_separate_steps(task2):
    _, p = task2
    _, fused = _first_direction(p, fused=True)
    _, plain = _first_direction(p, fused=False)
    assert not fused.failure and not plain.failure
    for name in ("K", "sigma", "dX", "dU"):
        assert _rel(getattr(fused, name), getattr(plain, name)) < 1e-12, name
    for name in ("dJ", "du_norm", "grad_norm"):
        assert abs(getattr(fused, name) - getattr(plain, name)) <= 1e-12 * abs(
            getattr(plain, name)
        ), name


def test_fused_armijo_update_equals_closed_loop_and_cost(task2):
    task, p = task2
    model, cost = p.model, p.cost
    X, d = _first_direction(p, fused=False)
    for gamma in (1.0, 0.3, 0.0):
        Xf, Uf, Jf = model.closed_loop_cost(X, p.U0, d.K, d.sigma, gamma, cost)
        Xs, Us = model.closed_loop(X, p.U0, d.K, d.sigma, gamma)
        np.testing.assert_array_equal(Xf, Xs)
        np.testing.assert_array_equal(Uf, Us)
        assert abs(Jf - cost.value(Xs, Us)) <= 1e-13 * cost.value(Xs, Us)
    J = cost.value(X, p.U0)
    a = armijo_search(model, cost, X, p.U0, J, d, task.newton)
    b = armijo_search(Separate(model), cost, X, p.U0, J, d, task.newton)
    assert a.gamma == b.gamma and abs(a.cost - b.cost) <= 1e-13 * b.cost
    # a diverging update is no decrease
    Xd, Ud, Jd = model.closed_loop_cost(X, p.U0, d.K, 1e200 * d.sigma, 1.0, cost)
    assert Jd == np.inf


@pytest.mark.parametrize("name", ["1", "2"])
def test_fused_solve_reaches_the_same_optimum(name):
    task = get_task(name)
    p = task.problem()
    fused = solve(p.model, p.cost, p.x0, p.U0, task.newton)
    plain = solve(Separate(p.model), p.cost, p.x0, p.U0, task.newton)
    assert fused.converged and plain.converged and fused.iterations == plain.iterations
    assert abs(fused.cost - plain.cost) <= 1e-10 * plain.cost
    assert _rel(fused.x, plain.x) < 1e-10 and _rel(fused.u, plain.u) < 1e-10
    assert _rel(fused.K, plain.K) < 1e-10


def test_fused_riccati_failure_is_reported_like_the_separate_steps(task2):
    _, p = task2
    model, cost = p.model, p.cost
    bad = type(cost).__new__(type(cost))  # the cost with an indefinite R (bypassing its checks)
    for field in ("Q", "R", "QT", "x_ref", "u_ref"):
        object.__setattr__(bad, field, getattr(cost, field))
    object.__setattr__(bad, "R", np.ascontiguousarray(-cost.R))
    res_f = solve(model, bad, p.x0, p.U0, NewtonOptions())
    res_s = solve(Separate(model), bad, p.x0, p.U0, NewtonOptions())
    assert res_f.status.value == res_s.status.value == "diverged"
    assert res_f.message == res_s.message and "Riccati pass failed at stage" in res_f.message


def test_workspace_reuse_keeps_results_apart_and_threads_apart():
    task = get_task("2", {"duration": 5.0})
    p = task.problem()
    first = solve(p.model, p.cost, p.x0, p.U0, task.newton)
    K, x = first.K.copy(), first.x.copy()
    other = get_task("1").problem()  # another horizon, then the same again
    solve(other.model, other.cost, other.x0, other.U0, task.newton)
    again = solve(p.model, p.cost, p.x0, p.U0, task.newton)
    np.testing.assert_array_equal(first.K, K)  # not overwritten by the later solves
    np.testing.assert_array_equal(first.x, x)
    np.testing.assert_array_equal(again.K, K)
    results = []
    threads = [
        threading.Thread(
            target=lambda: results.append(solve(p.model, p.cost, p.x0, p.U0, task.newton))
        )
        for _ in range(2)
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for res in results:
        np.testing.assert_array_equal(res.K, K)
        np.testing.assert_array_equal(res.x, x)


def test_diagonal_weights_shortcut_gives_the_same_numbers(monkeypatch):
    """Diagonal Q (every task's): the kernels skip the exact zeros, same results bitwise."""
    import quadmj.discrete as qd

    task = get_task("1")
    p = task.problem()
    assert qd._diagonal(p.cost.Q) and not qd._diagonal(np.ones((8, 8)))
    short = solve(p.model, p.cost, p.x0, p.U0, task.newton)
    monkeypatch.setattr(qd, "_diagonal", lambda M: False)
    dense = solve(p.model, p.cost, p.x0, p.U0, task.newton)
    np.testing.assert_array_equal(short.x, dense.x)
    np.testing.assert_array_equal(short.K, dense.K)
    assert short.cost == dense.cost and short.iterations == dense.iterations
