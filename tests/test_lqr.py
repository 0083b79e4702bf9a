"""The Riccati recursion against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from conftest import random_states

from quadmj import lqr, model
from quadmj.discrete import EulerQuadrotor
from quadmj.equilibria import hover
from quadmj.errors import InputError


def _random_lq(rng, T=6, n=4, m=2):
    A = rng.normal(size=(T, n, n)) * 0.5 + np.eye(n)
    B = rng.normal(size=(T, n, m))
    Ms = rng.normal(size=(T, n + m, n + m))
    H = np.einsum("tij,tkj->tik", Ms, Ms) + 0.1 * np.eye(n + m)
    Q, R, S = H[:, :n, :n], H[:, n:, n:], H[:, n:, :n]
    q, r = rng.normal(size=(T, n)), rng.normal(size=(T, m))
    Mt = rng.normal(size=(n, n))
    QT, qT = Mt @ Mt.T, rng.normal(size=n)
    return A, B, Q, R, S, q, r, QT, qT


def _kkt_solution(A, B, Q, R, S, q, r, QT, qT, dx0):
    """Solve the LQ problem as one equality-constrained QP (a plain dense KKT system)."""
    T, n, m = B.shape
    nz = (T + 1) * n + T * m
    xi = lambda t: slice(t * n, (t + 1) * n)  # noqa: E731
    ui = lambda t: slice((T + 1) * n + t * m, (T + 1) * n + (t + 1) * m)  # noqa: E731
    H, g = np.zeros((nz, nz)), np.zeros(nz)
    for t in range(T):
        H[xi(t), xi(t)] += Q[t]
        H[ui(t), ui(t)] += R[t]
        H[ui(t), xi(t)] += S[t]
        H[xi(t), ui(t)] += S[t].T
        g[xi(t)] += q[t]
        g[ui(t)] += r[t]
    H[xi(T), xi(T)] += QT
    g[xi(T)] += qT
    C, d = np.zeros(((T + 1) * n, nz)), np.zeros((T + 1) * n)
    C[xi(0), xi(0)] = np.eye(n)
    d[xi(0)] = dx0
    for t in range(T):
        rows = slice((t + 1) * n, (t + 2) * n)
        C[rows, xi(t + 1)] = -np.eye(n)
        C[rows, xi(t)] = A[t]
        C[rows, ui(t)] = B[t]
    K = np.block([[H, C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
    z = np.linalg.solve(K, np.concatenate([-g, d]))[:nz]
    X = z[: (T + 1) * n].reshape(T + 1, n)
    U = z[(T + 1) * n :].reshape(T, m)
    return X, U, 0.5 * z @ H @ z + g @ z


def test_affine_lqr_equals_the_kkt_solution(rng):
    for _ in range(5):
        A, B, Q, R, S, q, r, QT, qT = _random_lq(rng)
        res = lqr.riccati(A, B, Q, R, QT, S=S, q=q, r=r, qT=qT)
        assert res.ok
        dx0 = rng.normal(size=4)
        X_ref, U_ref, J_ref = _kkt_solution(A, B, Q, R, S, q, r, QT, qT, dx0)
        X, U = lqr.forward(A, B, res.K, res.sigma, dx0)
        np.testing.assert_allclose(U, U_ref, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(X, X_ref, rtol=1e-9, atol=1e-10)
        # the value function: J* = 1/2 dx0' P0 dx0 + p0' dx0 + c, with c from dx0 = 0
        _, _, J_zero = _kkt_solution(A, B, Q, R, S, q, r, QT, qT, np.zeros(4))
        assert 0.5 * dx0 @ res.P[0] @ dx0 + res.p[0] @ dx0 + J_zero == pytest.approx(
            J_ref, rel=1e-9
        )


def test_long_horizon_gains_converge_to_the_dare(rng):
    x, u = hover()
    A, B = model.jacobians(x, u, dt=0.01)
    Q = np.diag([20, 45, 5, 5, 4, 5, 20, 4.0])
    R = np.diag([1.0, 2.0])
    res = lqr.tvlqr(np.repeat(A[None], 4000, 0), np.repeat(B[None], 4000, 0), Q, R, np.eye(8))
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(res.P[0], P, rtol=1e-8, atol=1e-8 * np.abs(P).max())
    np.testing.assert_allclose(res.K[0], K, rtol=1e-8, atol=1e-8 * np.abs(K).max())
    np.testing.assert_array_equal(res.sigma, 0.0)


def test_riccati_stays_symmetric_psd_over_1e5_steps():
    """dt = 1e-3 near hover: the recursion must not drift (unsymmetrized it does)."""
    x, u = hover()
    x[2], x[3] = 0.2, -0.1
    A, B = model.jacobians(x, u, dt=1e-3)
    T = 100_000
    res = lqr.tvlqr(
        np.repeat(A[None], T, 0),
        np.repeat(B[None], T, 0),
        np.diag([100, 100, 100, 100, 10, 10, 10, 10.0]),
        np.diag([0.01, 0.01]),
        np.eye(8),
    )
    assert res.ok and np.all(np.isfinite(res.P))
    for t in (0, 1000, 50_000, T - 1):
        P = res.P[t]
        np.testing.assert_array_equal(P, P.T)
        w = np.linalg.eigvalsh(P)
        assert w[0] >= -1e-10 * w[-1]


def test_not_positive_definite_stage_is_reported():
    A = np.repeat(np.eye(2)[None], 5, 0)
    B = np.repeat(np.array([[1.0], [0.0]])[None], 5, 0)
    res = lqr.riccati(A, B, np.zeros((2, 2)), np.array([[-1.0]]), np.zeros((2, 2)))
    assert not res.ok and res.failed_stage == 4


def test_riccati_validates_shapes():
    with pytest.raises(InputError, match="A must be"):
        lqr.riccati(np.zeros((3, 2, 3)), np.zeros((3, 2, 1)), np.eye(2), np.eye(1), np.eye(2))
    with pytest.raises(InputError, match="Q must be"):
        lqr.riccati(np.zeros((3, 2, 2)), np.zeros((3, 2, 1)), np.eye(3), np.eye(1), np.eye(2))


def _plain_riccati(A, B, Q, R, QT, q, r, qT):
    """The textbook affine recursion in plain numpy, dense matrices (the slow reference)."""
    T, n, m = B.shape
    P, p = QT.copy(), qT.copy()
    K, sigma = np.empty((T, m, n)), np.empty((T, m))
    for t in range(T - 1, -1, -1):
        H = R + B[t].T @ P @ B[t]
        G = B[t].T @ P @ A[t]
        h = r[t] + B[t].T @ p
        K[t], sigma[t] = -np.linalg.solve(H, G), -np.linalg.solve(H, h)
        P, p = Q + A[t].T @ P @ A[t] + G.T @ K[t], q[t] + A[t].T @ p + G.T @ sigma[t]
    return K, sigma, P, p


def test_structured_quadrotor_pass_equals_a_dense_plain_loop(rng):
    """The 8x2 kernel that skips the structural zeros of A - I and B (``Structure``) gives
    the gains of a dense textbook loop, and the generic kernel the same numbers."""
    T = 40
    x, u = random_states(rng, T)
    A, B = model.jacobians(x, u, dt=0.01)
    st = EulerQuadrotor.structure
    assert st.covers(A, B) and len(st.dk) == 12 and len(st.bk) == 4
    Q = np.diag([20, 45, 5, 5, 4, 5, 20, 4.0])
    R = np.diag([1.0, 2.0])
    q, r, qT = rng.normal(size=(T, 8)), rng.normal(size=(T, 2)), rng.normal(size=8)
    res = lqr.riccati(A, B, Q, R, Q, q=q, r=r, qT=qT, structure=st)
    K, sigma, P0, p0 = _plain_riccati(A, B, Q, R, Q, q, r, qT)
    np.testing.assert_allclose(res.K, K, rtol=1e-9, atol=1e-9 * np.abs(K).max())
    np.testing.assert_allclose(res.sigma, sigma, rtol=1e-9, atol=1e-9 * np.abs(sigma).max())
    np.testing.assert_allclose(res.P[0], P0, rtol=1e-9, atol=1e-9 * np.abs(P0).max())
    np.testing.assert_allclose(res.p[0], p0, rtol=1e-9, atol=1e-9 * np.abs(p0).max())
    generic = lqr.Structure.dense(8, 2)
    K2, s2, P2, p2 = (np.empty_like(a) for a in (res.K, res.sigma, res.P, res.p))
    Q3, R3, S3 = Q[None].copy(), R[None].copy(), np.zeros((1, 2, 8))
    assert lqr.riccati_into(A, B, *generic, Q3, R3, S3, q, r, Q, qT, K2, s2, P2, p2) == -1
    np.testing.assert_allclose(K2, res.K, rtol=1e-12, atol=1e-12 * np.abs(K).max())
    # the quadrotor's own pass (its structure as compile-time constants): the same numbers
    from quadmj import discrete

    assert (discrete._DK, discrete._DJ) == tuple(zip(*model.JACOBIAN_NONZEROS[0]))
    assert (discrete._BK, discrete._BJ) == tuple(zip(*model.JACOBIAN_NONZEROS[1]))
    assert EulerQuadrotor.riccati_into(A, B, Q3, R3, S3, q, r, Q, qT, K2, s2, P2, p2) == -1
    np.testing.assert_array_equal(K2, res.K)


def test_structure_from_data_and_its_check():
    A = np.repeat(np.eye(3)[None], 2, 0)
    A[1, 0, 2] = 0.5
    B = np.zeros((2, 3, 1))
    B[0, 1, 0] = 1.0
    st = lqr.Structure.of(A, B)
    assert st.dk.tolist() == [0] and st.dj.tolist() == [2] and st.bk.tolist() == [1]
    A[0, 2, 1] = 1e-3
    assert not st.covers(A, B) and lqr.Structure.dense(3, 1).covers(A, B)
