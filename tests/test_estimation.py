"""The EKF against independent Kalman filters, its consistency, convergence and errors."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj import estimation as E
from quadmj import model as qm
from quadmj import sensors as S
from quadmj.errors import InputError
from quadmj.params import Params
from quadmj.sim import MujocoPlant

DT = 0.01
HOVER = np.array([Params().hover_thrust, 0.0])


def _plain_kf(A, B, C, Q, R, x0, P0, Y, U):
    """A textbook Kalman filter, numpy only: x_k|k for y_0..y_N (no predict before y_0)."""
    x, P = x0.copy(), P0.copy()
    out, covs = [], []
    for k, y in enumerate(Y):
        if k > 0:
            x = A @ x + B @ U[k - 1]
            P = A @ P @ A.T + Q
        S_ = C @ P @ C.T + R
        K = np.linalg.solve(S_, C @ P).T
        x = x + K @ (y - C @ x)
        IKC = np.eye(len(x)) - K @ C
        P = IKC @ P @ IKC.T + K @ R @ K.T
        out.append(x)
        covs.append(P)
    return np.array(out), np.array(covs)


def test_the_filter_on_a_linear_model_equals_an_independent_kalman_filter(rng):
    n, m, p = 6, 3, 2
    A = rng.standard_normal((n, n))
    A *= 0.98 / np.max(np.abs(np.linalg.eigvals(A)))  # stable, so errors do not grow
    B = rng.standard_normal((n, p))
    C = rng.standard_normal((m, n))
    Lq = 0.1 * rng.standard_normal((n, n))
    Q = Lq @ Lq.T + 1e-3 * np.eye(n)
    Lr = 0.2 * rng.standard_normal((m, m))
    R = Lr @ Lr.T + 1e-2 * np.eye(m)
    x0, P0 = rng.standard_normal(n), np.eye(n) * 2.0
    U = rng.standard_normal((300, p))
    Y = rng.standard_normal((301, m))
    ref_x, ref_P = _plain_kf(A, B, C, Q, R, x0, P0, Y, U)
    kf = E.LinearKalmanFilter(A, B, C, Q, R)
    kf.reset(x0, P0)
    for k in range(len(Y)):
        x = kf.update(Y[k], U[k - 1] if k else np.zeros(p))
        np.testing.assert_allclose(x, ref_x[k], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(kf.P, ref_P[k], rtol=1e-10, atol=1e-10)


def _plain_h(name, z, u, nd, nb):
    """The augmented measurement model in numpy: y = G (raw(x, u) + delta(z)), delta the
    IMU biases (the disturbance d does not enter h); returns y, dy/dz."""
    G = S.SensorSet(name).G
    x = z[:8]
    raw = S.raw_channels(x, u)
    Hx = S.measurement_jacobian(name, x, u)
    delta = np.zeros(S.NR)
    dd = np.zeros((S.NR, len(z)))
    if nb:
        delta[4:7] += z[8 + nd :]
        dd[4:7, 8 + nd :] = np.eye(3)
    H = G @ dd
    H[:, :8] += Hx
    return G @ (raw + delta), H


CASES = [
    (name, nd, nb, it)
    for name in S.SENSOR_SETS
    for nd, nb, it in ((0, 0, 1), (2, 0, 1), (2, 3, 1), (2, 3, 3))
    if nb == 0 or name == "pose+imu"
]


@pytest.mark.parametrize("name, nd, nb, iterations", CASES)
def test_quadrotor_ekf_equals_a_plain_numpy_ekf(rng, name, nd, nb, iterations):
    """The compiled step vs the (iterated, augmented) EKF written with numpy and quadmj's
    public model and measurement functions."""
    sset = S.SensorSet(name)
    pn = E.ProcessNoise()
    Su, Sa = pn.input_cov(), pn.accel_cov()
    Gam = np.vstack([0.5 * DT**2 * np.eye(4), DT * np.eye(4)])
    ekf = E.ExtendedKalmanFilter(
        sset,
        dt=DT,
        process_noise=pn,
        disturbance=bool(nd),
        imu_bias=bool(nb),
        iterations=iterations,
    )
    n = 8 + nd + nb
    x = np.array([0.1, -0.05, 0.2, 0.1, 0.3, -0.2, 0.5, -0.3])
    P = np.diag([0.01, 0.01, 0.1, 0.1, 0.2, 0.2, 0.5, 0.5]) ** 2
    ekf.reset(x, P)
    z, Pz = ekf.z.copy(), ekf.Pz.copy()
    assert z.shape == (n,)
    # The filter's R: the sensors' white noise plus the accelerometer model error.
    Rf = sset.R.copy()
    for i, ch in enumerate(sset.channels):
        if ch in ("acc_x", "acc_z"):
            Rf[i, i] += pn.accel_model**2
    np.testing.assert_allclose(ekf.R, Rf, rtol=1e-14)
    Qd = np.diag(
        [pn.disturbance**2] * nd + ([pn.accel_bias_walk**2] * 2 + [pn.gyro_bias_walk**2])[:nb]
    )
    x_true = x + np.array([0.005, -0.003, 0.05, -0.04, 0.1, 0.05, 0.3, -0.2])
    Lr = np.linalg.cholesky(sset.R)
    for k in range(60):
        u = HOVER + np.array([0.05 * np.sin(0.3 * k), 0.002 * np.cos(0.2 * k)])
        if k > 0:
            x_true = qm.step(x_true, u, dt=DT)
        y = S.measurement(name, x_true, u) + Lr @ rng.standard_normal(sset.m)
        if k > 0:
            A8, B = qm.jacobians(z[:8], u, dt=DT)
            A = np.eye(n)
            A[:8, :8] = A8
            zn = z.copy()
            zn[:8] = qm.step(z[:8], u, dt=DT)
            if nd:
                zn[4:6] += DT * z[8:10]
                A[4, 8] = A[5, 9] = DT
            Q = np.zeros((n, n))
            Q[:8, :8] = B @ Su @ B.T + Gam @ Sa @ Gam.T
            Q[8:, 8:] = Qd * DT
            z, Pz = zn, A @ Pz @ A.T + Q
        prior = z.copy()
        zi = z.copy()
        for it in range(iterations):
            h, H = _plain_h(name, zi, u, nd, nb)
            Sm = H @ Pz @ H.T + Rf
            K = np.linalg.solve(Sm, H @ Pz).T
            r = y - h - H @ (prior - zi)
            if it == 0:
                nis = r @ np.linalg.solve(Sm, r)
            zi = prior + K @ r
        z = zi
        IKH = np.eye(n) - K @ H
        Pz = IKH @ Pz @ IKH.T + K @ Rf @ K.T
        got = ekf.update(y, u)
        np.testing.assert_allclose(ekf.z, z, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(got, z[:8], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(ekf.Pz, Pz, rtol=1e-8, atol=1e-13)
        assert ekf.nis == pytest.approx(nis, rel=1e-8)


def test_nees_is_within_its_chi_square_bounds_on_the_nominal_model():
    """Monte Carlo on the filter's own model (the plant driven by the documented process
    noise, measured with white noise): the run-averaged NEES at each time lies within its
    95 % bounds about 95 % of the time, and its mean is ~n."""
    runs, steps = 40, 150
    sset = S.SensorSet("pose+encoder")
    pn = E.ProcessNoise()
    rng = np.random.default_rng(7)
    P0 = np.diag([0.005, 0.005, 0.05, 0.05, 0.1, 0.1, 0.3, 0.3]) ** 2
    Lr = np.linalg.cholesky(sset.R)
    su, sa = np.sqrt(np.diag(pn.input_cov())), np.sqrt(np.diag(pn.accel_cov()))
    values = np.zeros((runs, steps))
    for r in range(runs):
        x = rng.multivariate_normal(np.zeros(8), P0)
        ekf = E.ExtendedKalmanFilter(sset, dt=DT, process_noise=pn)
        ekf.reset(np.zeros(8), P0)
        u = np.zeros(2)
        for k in range(steps):
            if k > 0:
                u = HOVER - 0.3 * np.array([x[1] + 0.3 * x[5], x[3] * 0.02])
                x = qm.step(x, u + su * rng.standard_normal(2), dt=DT)
                a = sa * rng.standard_normal(4)
                x[:4] += 0.5 * DT**2 * a
                x[4:] += DT * a
            y = S.measurement("pose+encoder", x, u) + Lr @ rng.standard_normal(sset.m)
            xe = ekf.update(y, u)
            values[r, k] = (x - xe) @ np.linalg.solve(ekf.P, x - xe)
    lo, hi = E.chi2_bounds(8, runs)
    avg = values.mean(0)
    inside = np.mean((avg >= lo) & (avg <= hi))
    assert inside >= 0.85, (inside, lo, hi, avg.min(), avg.max())
    assert 7.0 < values.mean() < 9.0


@pytest.mark.parametrize("name", ["pose+encoder", "pose+imu"])
def test_estimate_converges_from_a_wrong_initial_load_angle(name):
    """MuJoCo twin, load swinging from alpha0 = 0.3 rad; the filter starts at alpha = 0
    (and zero rates). pose+imu has no load sensor: it finds the swing from the IMU, here
    trusted at its white noise (accel_model = 0: the nominal twin matches the model; the
    default 1 m/s^2 trades this speed for robustness to a mass mismatch)."""
    plant = MujocoPlant(dt=DT)
    x0 = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    plant.reset(x0)
    sens = S.Sensors(name, seed=1)
    ekf = E.ExtendedKalmanFilter(name, dt=DT, process_noise=E.ProcessNoise(accel_model=0.0))
    ekf.reset(np.zeros(8), np.diag([0.01, 0.01, 0.5, 0.1, 0.2, 0.2, 1.0, 1.0]) ** 2)
    u_prev = np.zeros(2)  # what the twin applies before the first control
    err, w_alpha = [], []
    for _ in range(200):
        y = sens.measure(plant.sensor_readings())
        xe = ekf.update(y, u_prev)
        err.append(xe - plant.state())
        w_alpha.append(plant.state()[6])
        # a crude PD hover on the estimate keeps the drone near the origin
        u_prev = HOVER + np.array(
            [
                -0.3 * xe[1] - 0.2 * xe[5],
                -0.02 * xe[3] - 0.004 * xe[7] + 0.002 * xe[0] + 0.003 * xe[4],
            ]
        )
        plant.step(u_prev)
    err = np.array(err)
    if name == "pose+imu":  # free fall before the first thrust: no tension, no alpha
        assert abs(err[0, 2]) > 0.25
    assert np.max(np.abs(err[100:, 2])) < 0.01  # within 10 mrad after 1 s
    swing = np.max(np.abs(w_alpha))  # ~3.3 rad/s
    assert np.max(np.abs(err[100:, 6])) < 0.1 * swing  # w_alpha within 10 % of the swing


def test_all_sensor_sets_observe_the_whole_state_along_task_2():
    """Observability Gramian over 0.5 s windows along the task-2 optimum (Newton's)."""
    from quadmj.runs import solve_task
    from quadmj.tasks import get_task

    _, res = solve_task(get_task("2"))
    X, U = res.x, res.u
    for name in S.SENSOR_SETS:
        obs = E.observability(name, X, U, dt=DT, window=0.5, stride=5.0)
        assert obs.observable, (name, obs.rank)
        assert np.max(obs.cond) < 1e4
        assert np.max(obs.crb[:, 2]) < 1e-3  # alpha to < 1 mrad from 0.5 s of data
    # Without positions (angle sensors only) xp, yp, vx, vy are unobservable: rank 4.
    H = S.measurement_jacobian("pose+encoder", X[1:], U)[:, 2:]
    obs = E.observability("pose+encoder", X, U, dt=DT, H=H, stride=10.0)
    assert np.all(obs.rank == 4) and not obs.observable
    assert np.all(np.isinf(obs.crb))


def test_unobservable_directions_grow_in_the_covariance_only():
    """Where the state is not observable (angles only), the filter does not invent
    information: the position's variance grows with the process noise, the angles' stays
    bounded, and the angle estimates still converge."""
    A, B = qm.jacobians(np.zeros(8), HOVER, dt=DT)
    C = S.measurement_jacobian("pose+encoder", np.zeros(8), HOVER)[2:]
    pn = E.ProcessNoise()
    Gam = np.vstack([0.5 * DT**2 * np.eye(4), DT * np.eye(4)])
    Q = B @ pn.input_cov() @ B.T + Gam @ pn.accel_cov() @ Gam.T
    kf = E.LinearKalmanFilter(A, B, C, Q, S.SensorSet("pose+encoder").R[2:, 2:])
    kf.reset(np.zeros(8), np.eye(8) * 1e-4)
    var = []
    for _ in range(500):
        kf.update(np.array([0.02, 0.02]), np.zeros(2))  # tilted, load in line: at rest
        var.append(np.diag(kf.P).copy())
    var = np.array(var)
    assert var[-1, 0] > 10 * var[100, 0]  # xp's variance keeps growing
    assert var[-1, 2] < 2 * var[100, 2]  # alpha's has converged
    np.testing.assert_allclose(kf.x[[2, 3]], [0.02, 0.02], atol=1e-3)


def test_bad_estimator_inputs_are_input_errors():
    with pytest.raises(InputError, match="estimator must be one of"):
        E.check_estimator("ukf")
    with pytest.raises(InputError, match="needs an estimator"):
        E.check_output_feedback("pose+imu", "none")
    assert E.check_output_feedback("full", "none") == ("full", "none")
    assert E.check_output_feedback(None, "ekf") == (None, "ekf")
    with pytest.raises(InputError, match="sensor set must be one of"):
        E.check_output_feedback("pose", "ekf")
    with pytest.raises(InputError, match="unknown process noise"):
        E.ProcessNoise.parse("force=1")
    with pytest.raises(InputError, match=">= 0"):
        E.ProcessNoise(accel_x=-1.0)
    ekf = E.ExtendedKalmanFilter("pose+encoder", dt=DT)
    with pytest.raises(InputError, match="P0"):
        ekf.reset(np.zeros(8), np.eye(3))
    with pytest.raises(InputError, match="x0_guess"):
        ekf.reset(np.zeros(7), np.eye(8))
    with pytest.raises(InputError, match="y must have shape"):
        ekf.update(np.zeros(3), HOVER)
    with pytest.raises(InputError, match="positive definite"):
        E.ExtendedKalmanFilter(S.SensorSet("pose+imu", noise="off"), dt=DT)
