"""The analytic model: equations, Euler step, exact Jacobians and second derivatives."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_states

from quadmj import model
from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.params import Params


def report_f(x, u, p: Params):
    """The Introduction's equations, typed in as printed (a plain, independent loop)."""
    xp, yp, a, th, vx, vy, wa, wt = x
    Fs, Fd = u
    M, m, J, g, L, l = p.M, p.m, p.J, p.g, p.L, p.l
    dvx = (m * L * wa**2 * np.sin(a) - Fs * (np.sin(th) - m / M * np.sin(a - th) * np.cos(a))) / (
        M + m
    )
    dvy = (
        -m * L * wa**2 * np.cos(a)
        + Fs * (np.cos(th) + m / M * np.sin(a - th) * np.sin(a))
        - (M + m) * g
    ) / (M + m)
    dwa = -Fs * np.sin(a - th) / (M * L)
    dwt = l * Fd / J
    return np.array([vx, vy, wa, wt, dvx, dvy, dwa, dwt])


def test_dynamics_match_the_report_equations(rng):
    p = Params()
    X, U = random_states(rng, 200)
    f = model.dynamics(X, U, params=p)
    ref = np.array([report_f(x, u, p) for x, u in zip(X, U)])
    np.testing.assert_allclose(f, ref, rtol=1e-13, atol=1e-12)


def test_dynamics_follow_from_lagrangian_mechanics(rng):
    """Newton's laws for drone + point load on a rigid massless link reproduce f."""
    p = Params()
    for x, u in zip(*random_states(rng, 20)):
        a, th, wa = x[2], x[3], x[6]
        Fs, Fd = u
        # Unknowns: ddx, ddy (drone), dwa, tension T along the link.
        e = np.array([np.sin(a), -np.cos(a)])  # pivot -> load
        n = np.array([np.cos(a), np.sin(a)])  # d e / d alpha
        thrust = Fs * np.array([-np.sin(th), np.cos(th)])
        # drone: M p'' = thrust + T e - M g ; load: m (p'' + L dwa n - L wa^2 e) = -T e - m g
        Amat = np.zeros((4, 4))
        rhs = np.zeros(4)
        Amat[0:2, 0:2] = p.M * np.eye(2)
        Amat[0:2, 3] = -e
        rhs[0:2] = thrust - p.M * p.g * np.array([0, 1])
        Amat[2:4, 0:2] = p.m * np.eye(2)
        Amat[2:4, 2] = p.m * p.L * n
        Amat[2:4, 3] = e
        rhs[2:4] = p.m * p.L * wa**2 * e - p.m * p.g * np.array([0, 1])
        ddx, ddy, dwa, _ = np.linalg.solve(Amat, rhs)
        f = model.dynamics(x, u, params=p)
        np.testing.assert_allclose(f[4:7], [ddx, ddy, dwa], rtol=1e-10, atol=1e-10)
        assert f[7] == pytest.approx(p.l * Fd / p.J)


def test_step_is_explicit_euler(rng):
    X, U = random_states(rng, 50)
    np.testing.assert_array_equal(model.step(X, U, dt=0.01), X + 0.01 * model.dynamics(X, U))


def test_single_and_batched_calls_agree(rng):
    X, U = random_states(rng, 7)
    A, B = model.jacobians(X, U, dt=0.02)
    for i in range(7):
        Ai, Bi = model.jacobians(X[i], U[i], dt=0.02)
        np.testing.assert_array_equal(Ai, A[i])
        np.testing.assert_array_equal(Bi, B[i])
    assert model.dynamics(X.reshape(7, 1, 8), U.reshape(7, 1, 2)).shape == (7, 1, 8)


def _central_fd(fun, z, eps=1e-6):
    cols = []
    for j in range(z.size):
        dz = np.zeros_like(z)
        dz[j] = eps
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("dt", [0.01, 0.001])
def test_jacobians_match_finite_differences(rng, dt):
    for x, u in zip(*random_states(rng, 30)):
        A, B = model.jacobians(x, u, dt=dt)
        z = np.concatenate([x, u])
        J_fd = _central_fd(lambda z: model.step(z[:8], z[8:], dt=dt), z)
        J = np.hstack([A, B])
        # relative to the largest entry of the Euler-step Jacobian (I + dt df/dz)
        err = np.max(np.abs(J - J_fd)) / np.max(np.abs(J_fd))
        assert err <= 1e-7, err
        # the dt-part alone (where all the model lives) also agrees
        Ac, Bc = model.continuous_jacobians(x, u)
        Jc_fd = _central_fd(lambda z: model.dynamics(z[:8], z[8:]), z)
        assert np.max(np.abs(np.hstack([Ac, Bc]) - Jc_fd)) <= 1e-7 * np.max(np.abs(Jc_fd))


def test_dynamics_hessian_matches_finite_differences_of_jacobians(rng):
    for x, u in zip(*random_states(rng, 20)):
        lam = rng.normal(size=8)
        H = model.dynamics_hessian(x, u, lam)
        z = np.concatenate([x, u])

        def grad(z, lam=lam):
            Ac, Bc = model.continuous_jacobians(z[:8], z[8:])
            return lam @ np.hstack([Ac, Bc])

        H_fd = _central_fd(grad, z)
        np.testing.assert_allclose(H, H.T, atol=0)
        assert np.max(np.abs(H - H_fd)) <= 1e-6 * max(np.max(np.abs(H_fd)), 1.0)


def test_hover_is_an_exact_fixed_point():
    for xp, yp in [(0, 0), (2, 1), (-3.25, 7.5)]:
        x, u = hover(xp, yp)
        np.testing.assert_array_equal(model.step(x, u, dt=0.01), x)
        np.testing.assert_array_equal(model.rollout(x, np.tile(u, (1000, 1)), dt=0.01)[-1], x)


def test_rollout_matches_repeated_steps(rng):
    x0 = np.zeros(8)
    x0[2:4] = 0.3, 0.25
    U = np.column_stack([0.7 + 0.1 * rng.normal(size=40), 0.01 * rng.normal(size=40)])
    X = model.rollout(x0, U, dt=0.01)
    x = x0
    for t in range(40):
        x = model.step(x, U[t], dt=0.01)
        np.testing.assert_array_equal(X[t + 1], x)


def test_parameters_enter_the_model():
    x = np.array([0, 0, 0.2, -0.1, 0, 0, 1.0, 0])
    u = np.array([0.8, 0.01])
    base = model.dynamics(x, u)
    for field in ("M", "m", "J", "g", "L", "l"):
        changed = model.dynamics(
            x, u, params=Params().replace(**{field: 1.5 * getattr(Params(), field)})
        )
        assert not np.allclose(changed, base), field


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: model.dynamics(np.zeros(7), np.zeros(2)), r"x must have shape \[\.\.\., 8\]"),
        (lambda: model.dynamics(np.zeros(8), np.zeros(3)), r"u must have shape \[\.\.\., 2\]"),
        (lambda: model.dynamics(np.zeros((4, 8)), np.zeros((3, 2))), "same leading shape"),
        (lambda: model.dynamics(np.full(8, np.nan), np.zeros(2)), "x must be finite"),
        (lambda: model.step(np.zeros(8), [np.inf, 0], dt=0.01), "u must be finite"),
        (lambda: model.step(np.zeros(8), np.zeros(2), dt=-0.01), "dt must be a positive"),
        (lambda: model.jacobians(np.zeros(8), np.zeros(2), dt=0.0), "dt must be a positive"),
        (lambda: model.dynamics("abc", np.zeros(2)), "x must be a numeric array"),
        (lambda: model.rollout(np.zeros(8), np.zeros(2), dt=0.01), r"U must have shape|x0 must be"),
        (lambda: model.dynamics_hessian(np.zeros(8), np.zeros(2), np.zeros(3)), "lam must"),
    ],
)
def test_bad_input_names_the_argument(call, match):
    with pytest.raises(InputError, match=match):
        call()
    assert issubclass(InputError, ValueError)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("M", 0.0, "positive"),
        ("L", -0.2, "positive"),
        ("J", float("nan"), "finite"),
        ("g", float("inf"), "finite"),
        ("m", "heavy", "real number"),
        ("l", True, "real number"),
    ],
)
def test_params_are_validated(field, value, match):
    with pytest.raises(InputError, match=f"Params.{field} must be .*{match}"):
        Params(**{field: value})


def test_params_defaults_are_table_1():
    p = Params()
    assert (p.M, p.m, p.J, p.g, p.L, p.l) == (0.028, 0.04, 0.001, 9.81, 0.2, 0.05)
    assert p.hover_thrust == pytest.approx(0.66708)
    with pytest.raises(AttributeError):
        p.M = 1.0  # frozen
