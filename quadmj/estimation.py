"""State estimation: an extended Kalman filter on the analytic model, at the control rate.

Notation (``quadmj.model``, ``quadmj.sensors``): x [8] state, u [2] input, y [m] a sensor
set's measurement, h(x, u) its model, dt the control period. Index k counts control
samples; x_k|k is the estimate after the measurement y_k.

Model (explicit Euler, exactly the design model of the controllers):

  x_k = F(x_k-1, u_k-1) + w_k-1,   F(x, u) = x + dt f(x, u),   w ~ N(0, Q_k-1)
  y_k = h(x_k, u_k-1) + v_k,       v ~ N(0, R)

(the accelerometer samples under the input that acts, the previous control). A_k = dF/dx,
B_k = dF/du, H_k = dh/dx are the exact Jacobians of ``quadmj.model`` / ``quadmj.sensors``.

Process noise (``ProcessNoise``), the sum of two documented sources:

  Q = B Sigma_u B' + Gam Sigma_a Gam',   Gam = [dt^2/2 I_4; dt I_4]

  * input noise Sigma_u = diag(force_sum^2, force_diff^2) [N^2]: the rotors do not give the
    commanded thrust (lag, limits, a rotor arm or mass that differs from the model's);
  * acceleration noise Sigma_a = diag(accel_x^2, accel_y^2, accel_alpha^2, accel_theta^2)
    (m/s^2, rad/s^2): white accelerations on (xp, yp, alpha, theta) over a sample
    (discrete white-noise acceleration model), for unmodelled forces (drag, wind, a heavier
    load or drone).

EKF step (``update(y, u_prev)``), the textbook form with Joseph's covariance update:

  predict  x- = F(x, u_prev),  P- = A P A' + Q        (skipped on the first sample)
  update   r = y - h(x-, u_prev),  S = H P- H' + R,  K = P- H' S^-1
           x = x- + K r,  P = (I - K H) P- (I - K H)' + K R K',  NIS = r' S^-1 r

Augmented states (``ExtendedKalmanFilter``): a disturbance acceleration d [2] on (vx, vy)
(a random walk; offset-free estimation under constant model errors) and, optionally, the
IMU biases b [3]; the filter's R adds an accelerometer model error (``ProcessNoise.
accel_model``) to the sensors' white noise. ``iterations`` > 1 is the iterated EKF
(estimator "iekf"). One step is a single compiled kernel (numba, like the Newton
kernels), 5-7 us.

Consistency: the normalized estimation error squared NEES_k = e_k' P_k^-1 e_k (e = x -
x_est) of a consistent filter is chi-square with n = 8 degrees of freedom; its average
over N samples lies within ``chi2_bounds(n, N)`` with probability 0.95 (``nees``).
"""

from __future__ import annotations

import dataclasses
import time

import numba
import numpy as np

from quadmj import model as qm
from quadmj.checks import nonnegative_fields, number_mapping
from quadmj.errors import InputError
from quadmj.io import parse_pairs
from quadmj.params import Params
from quadmj.sensors import SensorSet, check_sensor_set, measurement_jacobian

__all__ = [
    "ESTIMATORS",
    "ExtendedKalmanFilter",
    "LinearKalmanFilter",
    "Observability",
    "OutputFeedback",
    "ProcessNoise",
    "check_estimator",
    "check_output_feedback",
    "chi2_bounds",
    "estimation_metrics",
    "make_output_feedback",
    "nees",
    "observability",
]

#: Estimator names: "ekf"; "iekf", the iterated EKF (``IEKF_ITERATIONS`` Gauss-Newton
#: iterations of the update: better after a large initial error); "none": the controller
#: reads the measurement itself (``full`` only).
ESTIMATORS = ("ekf", "iekf", "none")
IEKF_ITERATIONS = 3

_jit = numba.njit(cache=True, nogil=True)


def check_estimator(name) -> str:
    """``name`` if it is an estimator (``ESTIMATORS``), else InputError."""
    if not isinstance(name, str) or name not in ESTIMATORS:
        raise InputError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {name!r}")
    return name


def check_output_feedback(sensors, estimator) -> tuple[str | None, str]:
    """Validate a (sensor set, estimator) pair, the campaign axes of output feedback.

    sensors: None (the controller reads the true state, optionally with ``noise_std``) or
    a ``quadmj.sensors.SENSOR_SETS`` name; estimator: ``ESTIMATORS``. Without an
    estimator the controller reads y itself, which is a state only for ``full``.
    """
    estimator = check_estimator(estimator)
    if sensors is None:
        return None, estimator
    sensors = check_sensor_set(sensors)
    if estimator == "none" and sensors != "full":
        raise InputError(
            f"sensor set {sensors!r} does not measure the whole state: it needs an "
            "estimator (--estimator ekf); only 'full' runs with --estimator none"
        )
    return sensors, estimator


@dataclasses.dataclass(frozen=True)
class ProcessNoise:
    """Standard deviations of the process noise (see the module docstring).

    force_sum, force_diff [N]: input noise on Fs and Fd; accel_x, accel_y [m/s^2],
    accel_alpha, accel_theta [rad/s^2]: white accelerations per coordinate; disturbance
    [m/s^2/sqrt(s)]: random walk of the estimated disturbance acceleration (d, a constant
    force the model lacks: a mass mismatch, steady wind); disturbance0 [m/s^2]: its initial
    std; accel_bias_walk [m/s^2/sqrt(s)], gyro_bias_walk [rad/s/sqrt(s)]: random walks of
    the estimated IMU biases (their initial std is the sensor noise's bias std);
    accel_model [m/s^2]: the std of the accelerometer model's own error, added to the
    sensor's white noise in the filter's R: h predicts the specific force from the design
    model's masses and the commanded thrust, so a lighter load (less tension), a rotor lag
    or drag makes it wrong by far more than the sensor's 0.012 m/s^2 (a load x0.5 at hover:
    ~7 m/s^2 on acc_z). Trusted at its white noise, the accelerometer then drives the
    estimate (and the loop) unstable; at 1 m/s^2 it still fixes alpha - theta to ~0.07 rad
    per sample (acc_x ~ 14 m/s^2 per rad) and the dynamics do the rest.
    """

    force_sum: float = 0.02
    force_diff: float = 0.002
    accel_x: float = 0.3
    accel_y: float = 0.3
    accel_alpha: float = 3.0
    accel_theta: float = 3.0
    disturbance: float = 0.05
    disturbance0: float = 1.0
    accel_bias_walk: float = 1e-3
    gyro_bias_walk: float = 1e-4
    accel_model: float = 1.0

    def __post_init__(self) -> None:
        nonnegative_fields(self, "process noise")

    @classmethod
    def parse(cls, spec) -> ProcessNoise:
        """``"force_sum=0.05,accel_x=1"`` (or a mapping, or None) -> ProcessNoise."""
        if isinstance(spec, ProcessNoise):
            return spec
        if spec is None:
            return cls()
        if isinstance(spec, str):
            spec = parse_pairs(spec, "process noise")
        return cls(**number_mapping(spec, "process noise", tuple(cls.__dataclass_fields__)))

    def input_cov(self) -> np.ndarray:
        return np.diag([self.force_sum**2, self.force_diff**2])

    def accel_cov(self) -> np.ndarray:
        return np.diag([self.accel_x**2, self.accel_y**2, self.accel_alpha**2, self.accel_theta**2])

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------------------
# Compiled kernels: the generic Kalman algebra, then the two models.
# ----------------------------------------------------------------------------------------


@_jit
def predict_cov_into(P, A, Qk, T):
    """P <- A P A' + Qk (symmetrized); T [n, n] scratch."""
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * P[k, j]
            T[i, j] = acc
    for i in range(n):
        for j in range(i + 1):
            acc = Qk[i, j]
            for k in range(n):
                acc += T[i, k] * A[j, k]
            P[i, j] = acc
            P[j, i] = acc


@_jit
def kalman_update_into(x, P, r, H, R, update_P=True):
    """The measurement update of the module docstring, in place on x [n] (and P [n, n]
    when ``update_P``), with innovation r [m], H [m, n], R [m, m]; returns NIS (r' S^-1 r;
    inf if S is not positive definite)."""
    n, m = P.shape[0], H.shape[0]
    PHt = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                acc += P[i, k] * H[j, k]
            PHt[i, j] = acc
    S = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = R[i, j]
            for k in range(n):
                acc += H[i, k] * PHt[k, j]
            S[i, j] = acc
            S[j, i] = acc
    # Cholesky S = L L' (lower, in place).
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= S[j, k] * S[j, k]
        if not d > 0.0:
            return np.inf
        d = np.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, m):
            acc = S[i, j]
            for k in range(j):
                acc -= S[i, k] * S[j, k]
            S[i, j] = acc / d
    # K' = S^-1 (P H')' by two triangular solves per column of K' (rows of K).
    K = np.empty((n, m))
    z = np.empty(m)
    for i in range(n):
        for j in range(m):
            acc = PHt[i, j]
            for k in range(j):
                acc -= S[j, k] * z[k]
            z[j] = acc / S[j, j]
        for j in range(m - 1, -1, -1):
            acc = z[j]
            for k in range(j + 1, m):
                acc -= S[k, j] * K[i, k]
            K[i, j] = acc / S[j, j]
    # NIS = |L^-1 r|^2.
    nis = 0.0
    for j in range(m):
        acc = r[j]
        for k in range(j):
            acc -= S[j, k] * z[k]
        z[j] = acc / S[j, j]
        nis += z[j] * z[j]
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += K[i, j] * r[j]
        x[i] += acc
    if not update_P:
        return nis
    # Joseph form: P = (I - K H) P (I - K H)' + K R K'.
    IKH = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = 1.0 if i == j else 0.0
            for k in range(m):
                acc -= K[i, k] * H[k, j]
            IKH[i, j] = acc
    T = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += IKH[i, k] * P[k, j]
            T[i, j] = acc
    KR = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += K[i, k] * R[k, j]
            KR[i, j] = acc
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += T[i, k] * IKH[j, k]
            for k in range(m):
                acc += KR[i, k] * K[j, k]
            P[i, j] = acc
            P[j, i] = acc
    return nis


@_jit
def quad_measure_into(z, u, p, G, nd, nb, f, Ac, Bc, raw, Hraw, yhat, H):
    """yhat [m] = h(z, u) and H [m, n] = dh/dz of the augmented state z = [x (8), d (nd),
    b (nb)]: the raw channels of ``quadmj.sensors`` with the IMU biases b added to (acc_x,
    acc_z, gyro). The disturbance d is a model error of the velocity dynamics, not a
    measured force: it does not enter h (were it in the accelerometer, the large innovations
    of the first samples would leak into it and bias alpha for seconds).
    Scratch: f [8], Ac [8, 8], Bc [8, 2], raw [15], Hraw [15, n]."""
    n = z.shape[0]
    qm.f_into(z, u, p, f)
    qm.continuous_jacobians_into(z, u, p, Ac, Bc)
    g = p[3]
    st, ct = np.sin(z[3]), np.cos(z[3])
    sx, sz = f[4], f[5] + g
    for i in range(15):
        raw[i] = 0.0
        for j in range(n):
            Hraw[i, j] = 0.0
    raw[0] = z[0]
    raw[1] = z[1]
    raw[2] = z[3]
    raw[3] = z[2] - z[3]
    raw[4] = ct * sx + st * sz
    raw[5] = -st * sx + ct * sz
    raw[6] = z[7]
    for i in range(8):
        raw[7 + i] = z[i]
        Hraw[7 + i, i] = 1.0
    Hraw[0, 0] = 1.0
    Hraw[1, 1] = 1.0
    Hraw[2, 3] = 1.0
    Hraw[3, 2] = 1.0
    Hraw[3, 3] = -1.0
    for j in range(8):
        Hraw[4, j] = ct * Ac[4, j] + st * Ac[5, j]
        Hraw[5, j] = -st * Ac[4, j] + ct * Ac[5, j]
    Hraw[4, 3] += raw[5]
    Hraw[5, 3] -= raw[4]
    Hraw[6, 7] = 1.0
    if nb:
        o = 8 + nd
        for c in range(3):
            raw[4 + c] += z[o + c]
            Hraw[4 + c, o + c] = 1.0
    for i in range(G.shape[0]):
        acc = 0.0
        for k in range(15):
            acc += G[i, k] * raw[k]
        yhat[i] = acc
        for j in range(n):
            acc = 0.0
            for k in range(15):
                acc += G[i, k] * Hraw[k, j]
            H[i, j] = acc


@_jit
def quad_ekf_step(z, P, u, y, p, dt, G, Su, Sa, Sd, Sb, R, predict, iterations, nd, nb):
    """One EKF step of the quadrotor in place on z [n], P [n, n] (module docstring), with
    n = 8 + nd + nb: the state, nd = 2 disturbance accelerations on (vx, vy) [m/s^2] and
    nb = 3 IMU biases (random walks: Sd [2], Sb [3] variances per second). G [m, 15] the
    sensor set, Su [2, 2], Sa [4, 4] process noise, R [m, m]. Returns NIS.
    ``iterations`` > 1: the iterated EKF (Gauss-Newton on the update, relinearizing h at
    each iterate z_i: z_i+1 = z- + K_i (y - h(z_i) - H_i (z- - z_i)))."""
    n, m = z.shape[0], G.shape[0]
    f = np.empty(8)
    Ac, Bc = np.empty((8, 8)), np.empty((8, 2))
    if predict:
        A = np.zeros((n, n))
        B = np.empty((8, 2))
        qm.jacobians_into(z, u, p, dt, Ac, B)
        xn = np.empty(8)
        qm.step_into(z, u, p, dt, xn)
        for i in range(8):
            for j in range(8):
                A[i, j] = Ac[i, j]
        for i in range(8, n):
            A[i, i] = 1.0
        if nd:  # vx+ = vx + dt (f4 + d_x), vy+ likewise
            xn[4] += dt * z[8]
            xn[5] += dt * z[9]
            A[4, 8] = dt
            A[5, 9] = dt
        for i in range(8):
            z[i] = xn[i]
        Qk = np.zeros((n, n))
        for i in range(8):
            for j in range(8):
                acc = 0.0
                for a in range(2):
                    for b in range(2):
                        acc += B[i, a] * Su[a, b] * B[j, b]
                Qk[i, j] = acc
        # Gam = [dt^2/2 I_4; dt I_4]: coordinate c drives rows c and c + 4.
        h2 = 0.5 * dt * dt
        for a in range(4):
            for b in range(4):
                s = Sa[a, b]
                Qk[a, b] += h2 * h2 * s
                Qk[a, 4 + b] += h2 * dt * s
                Qk[4 + a, b] += dt * h2 * s
                Qk[4 + a, 4 + b] += dt * dt * s
        for i in range(nd):
            Qk[8 + i, 8 + i] = Sd[i] * dt
        for i in range(nb):
            Qk[8 + nd + i, 8 + nd + i] = Sb[i] * dt
        predict_cov_into(P, A, Qk, np.empty((n, n)))
    raw = np.empty(15)
    Hraw = np.empty((15, n))
    yhat = np.empty(m)
    H = np.empty((m, n))
    r = np.empty(m)
    prior = z.copy()
    zi = z.copy()
    nis = 0.0
    for it in range(iterations):
        quad_measure_into(zi, u, p, G, nd, nb, f, Ac, Bc, raw, Hraw, yhat, H)
        for i in range(m):
            acc = y[i] - yhat[i]
            for j in range(n):
                acc -= H[i, j] * (prior[j] - zi[j])
            r[i] = acc
        for i in range(n):
            z[i] = prior[i]
        v = kalman_update_into(z, P, r, H, R, it == iterations - 1)
        if it == 0:
            nis = v
        for i in range(n):
            zi[i] = z[i]
    return nis


@_jit
def linear_kf_step(x, P, u, y, A, B, C, Q, R, predict):
    """One step of the same filter on x+ = A x + B u + w, y = C x + v (in place)."""
    n, m = x.shape[0], C.shape[0]
    if predict:
        xn = np.empty(n)
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += A[i, j] * x[j]
            for j in range(B.shape[1]):
                acc += B[i, j] * u[j]
            xn[i] = acc
        for i in range(n):
            x[i] = xn[i]
        predict_cov_into(P, A, Q, np.empty((n, n)))
    r = np.empty(m)
    for i in range(m):
        acc = y[i]
        for j in range(n):
            acc -= C[i, j] * x[j]
        r[i] = acc
    return kalman_update_into(x, P, r, C, R)


@_jit
def observe_step(raw, noise, k, consts, ints, G, R, z, Pz, u, predict, Y, Xe, Ps):
    """The closed loop's fused step at sample k: Y[k] = G raw + noise[k] (raw [15] clean
    channels, noise [N, m] the run's noise and bias), ``quad_ekf_step`` in place on z, Pz,
    and Xe[k] [8], Ps[k] [8, 8] = the state's estimate and covariance. Returns NIS.
    consts = [p (6), dt, Su (4), Sa (16), Sd (2), Sb (3)], ints = [iterations, nd, nb]
    (``ExtendedKalmanFilter._packed``; few arguments: each costs ~0.1 us to pass)."""
    m = G.shape[0]
    y = Y[k]
    for i in range(m):
        acc = noise[k, i]
        for j in range(15):
            acc += G[i, j] * raw[j]
        y[i] = acc
    p = consts[0:6]
    dt = consts[6]
    Su = consts[7:11].reshape((2, 2))
    Sa = consts[11:27].reshape((4, 4))
    Sd = consts[27:29]
    Sb = consts[29:32]
    nis = quad_ekf_step(
        z, Pz, u, y, p, dt, G, Su, Sa, Sd, Sb, R, predict, ints[0], ints[1], ints[2]
    )
    x, P = Xe[k], Ps[k]
    for i in range(8):
        x[i] = z[i]
        for j in range(8):
            P[i, j] = Pz[i, j]
    return nis


# ----------------------------------------------------------------------------------------
# Filters.
# ----------------------------------------------------------------------------------------


def _check_cov(P, n: int, name: str) -> np.ndarray:
    try:
        P = np.array(P, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric [{n}, {n}] matrix or [{n}] std") from None
    if P.shape == (n,):
        P = np.diag(P**2)  # a vector is read as standard deviations
    if P.shape != (n, n) or not np.all(np.isfinite(P)):
        raise InputError(f"{name} must be a finite [{n}, {n}] covariance (or [{n}] std)")
    P = 0.5 * (P + P.T)
    if np.min(np.linalg.eigvalsh(P)) < -1e-10 * np.abs(P).max():
        raise InputError(f"{name} must be positive semi-definite")
    return P


#: Default initial standard deviations of the quadrotor EKF [8]: the start is known to a
#: few cm, the angles to 0.5 rad, the velocities to 0.5 m/s, the rates to 3 rad/s.
P0_STD = (0.05, 0.05, 0.5, 0.5, 0.5, 0.5, 3.0, 3.0)


class _KalmanBase:
    """Shared interface: ``reset(x0_guess, P0=None)``, ``x = update(y, u_prev)``, ``.x``,
    ``.P``, ``.nis`` (of the last update), ``.stats`` (per-step wall times [us])."""

    name = "kf"
    n = 0
    m = 0
    P0_default: np.ndarray | None = None

    def reset(self, x0_guess, P0=None) -> None:
        if P0 is None:
            P0 = self.P0_default if self.P0_default is not None else np.eye(self.n)
        x0 = np.array(x0_guess, dtype=float)
        if x0.shape != (self.n,) or not np.all(np.isfinite(x0)):
            raise InputError(f"x0_guess must be a finite [{self.n}] state, got {x0.shape}")
        self.x = np.ascontiguousarray(x0)
        self.P = np.ascontiguousarray(_check_cov(P0, self.n, "P0"))
        self.nis = float("nan")
        self._first = True
        self.stats = {"step_time_us": []}

    def update(self, y, u_prev) -> np.ndarray:
        """Fuse the measurement y [m] taken under the input u_prev [2] (applied since the
        previous update, which it predicts over); returns the estimate x_k|k (a copy)."""
        t0 = time.perf_counter()
        y = np.ascontiguousarray(y, dtype=float)
        u = np.ascontiguousarray(u_prev, dtype=float)
        if y.shape != (self.m,):
            raise InputError(f"y must have shape ({self.m},), got {y.shape}")
        self.nis = self._step(y, u, not self._first)
        self._first = False
        self.stats["step_time_us"].append((time.perf_counter() - t0) * 1e6)
        return self.x.copy()

    def _step(self, y, u, predict: bool) -> float:  # pragma: no cover - abstract
        raise NotImplementedError


class ExtendedKalmanFilter(_KalmanBase):
    """The EKF of the module docstring for a ``quadmj.sensors.SensorSet``.

    sensors: a SensorSet (or a set name, default noise); dt: control period [s]; params:
    the design model's parameters; process_noise: ``ProcessNoise``; R: the filter's
    measurement covariance [m, m] (default the sensor set's white-noise R plus the
    accelerometer model error ``ProcessNoise.accel_model``); P0: the
    initial covariance of x used by ``reset(x0_guess)`` (default ``P0_STD``); iterations:
    1 = EKF, more = iterated EKF updates.

    Augmented states (offset-free estimation): ``disturbance`` adds d [2], a disturbance
    acceleration on (vx, vy) that the model lacks (a random walk; it makes the estimate
    unbiased at steady state under a constant model error, e.g. a heavier load, so that the
    controller's integral action removes the true offset, not an estimated one);
    ``imu_bias`` (off by default) adds b [3], the accelerometer (body x, z) and gyro
    biases: with pose+imu, alpha - theta and acc_x's bias are then told apart only through
    the drone's acceleration response, so the load angle becomes weakly observable and
    converges over seconds instead of ~0.1 s; without it the bias shifts alpha by
    b_x M / (m g) (1.4 mrad for 0.02 m/s^2), which the integral action absorbs.
    ``.x``, ``.P`` are the state's estimate and covariance [8, 8];
    ``.z``, ``.Pz`` the augmented ones; ``.d``, ``.b`` the extra estimates.
    """

    name = "ekf"
    n = qm.NX

    def __init__(
        self,
        sensors: SensorSet | str,
        *,
        dt: float,
        params: Params | None = None,
        process_noise: ProcessNoise | None = None,
        R=None,
        P0=None,
        iterations: int = 1,
        disturbance: bool = True,
        imu_bias: bool = False,
    ) -> None:
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)):
            raise InputError(f"iterations must be an integer >= 1, got {iterations!r}")
        if not 1 <= iterations <= 20:
            raise InputError(f"iterations must be in 1..20, got {iterations}")
        self.iterations = int(iterations)
        self.P0_default = _check_cov(P0_STD if P0 is None else P0, qm.NX, "P0")
        self.sensors = SensorSet(sensors) if isinstance(sensors, str) else sensors
        if not isinstance(self.sensors, SensorSet):
            raise InputError(f"sensors must be a SensorSet or a set name, got {sensors!r}")
        self.dt = qm.check_dt(dt)
        self.params = params or Params()
        self.process_noise = pn = ProcessNoise.parse(process_noise)
        self.m = self.sensors.m
        self.nd = 2 if disturbance else 0
        if imu_bias and not self.sensors.uses_imu:
            raise InputError(f"imu_bias needs a sensor set with an IMU, not {self.sensors.name!r}")
        self.nb = 3 if imu_bias else 0
        self.nz = qm.NX + self.nd + self.nb
        self._p = self.params.as_array()
        self._G = np.ascontiguousarray(self.sensors.G)
        self._Su = pn.input_cov()
        self._Sa = pn.accel_cov()
        self._Sd = np.full(2, pn.disturbance**2)
        self._Sb = np.array([pn.accel_bias_walk**2] * 2 + [pn.gyro_bias_walk**2])
        noise = self.sensors.noise
        self._z0_var = np.array(
            [pn.disturbance0**2] * self.nd
            + ([noise.accel_bias**2] * 2 + [noise.gyro_bias**2])[: self.nb]
        )
        if R is None:  # the sensors' white noise plus the accelerometer model's error
            G = self.sensors.G
            model_var = np.zeros(G.shape[1])
            model_var[4:6] = pn.accel_model**2
            R = self.sensors.R + (G * model_var) @ G.T
        self.R = np.ascontiguousarray(_check_cov(R, self.m, "R"), dtype=float)
        if np.min(np.linalg.eigvalsh(self.R)) <= 0:
            raise InputError(
                "the measurement covariance R must be positive definite (a sensor set with "
                "zero noise needs an explicit R for the filter)"
            )
        self._packed = (
            np.concatenate(
                [self._p, [self.dt], self._Su.ravel(), self._Sa.ravel(), self._Sd, self._Sb]
            ),
            np.array([self.iterations, self.nd, self.nb], dtype=np.int64),
        )
        self.reset(np.zeros(self.n))

    def reset(self, x0_guess, P0=None) -> None:
        """Start at x0_guess [8] with covariance P0 [8, 8] (or std [8]; default the
        constructor's); disturbance and biases start at 0 with their prior stds."""
        super().reset(x0_guess, P0)
        self.z = np.zeros(self.nz)
        self.z[: self.n] = self.x
        self.Pz = np.zeros((self.nz, self.nz))
        self.Pz[: self.n, : self.n] = self.P
        self.Pz[self.n :, self.n :] = np.diag(np.maximum(self._z0_var, 1e-12))
        self.x = self.z[: self.n]  # views: the kernel updates z and Pz in place
        self.P = self.Pz[: self.n, : self.n]

    @property
    def d(self) -> np.ndarray:
        """Estimated disturbance acceleration on (vx, vy) [2] (m/s^2), or empty."""
        return self.z[8 : 8 + self.nd].copy()

    @property
    def b(self) -> np.ndarray:
        """Estimated IMU biases (acc_x, acc_z [m/s^2], gyro [rad/s]), or empty."""
        return self.z[8 + self.nd :].copy()

    def step_unchecked(self, y: np.ndarray, u: np.ndarray) -> float:
        """``update`` without validation or timing (y [m], u [2] contiguous float64, as
        the closed loop gives them); updates ``.x``, ``.P`` in place, returns NIS."""
        nis = self._step(y, u, not self._first)
        self._first = False
        return nis

    def _step(self, y, u, predict: bool) -> float:
        nis = quad_ekf_step(
            self.z,
            self.Pz,
            u,
            y,
            self._p,
            self.dt,
            self._G,
            self._Su,
            self._Sa,
            self._Sd,
            self._Sb,
            self.R,
            predict,
            self.iterations,
            self.nd,
            self.nb,
        )
        return nis


class LinearKalmanFilter(_KalmanBase):
    """The same filter (same compiled algebra) on x+ = A x + B u + w, y = C x + v; Q [n, n]
    and R [m, m] the noise covariances. For tests against an independent Kalman filter."""

    name = "kf"

    def __init__(self, A, B, C, Q, R) -> None:
        self.A = np.ascontiguousarray(A, dtype=float)
        self.n = self.A.shape[0]
        self.B = np.ascontiguousarray(B, dtype=float).reshape(self.n, -1)
        self.C = np.ascontiguousarray(C, dtype=float).reshape(-1, self.n)
        self.m = self.C.shape[0]
        self.Q = np.ascontiguousarray(_check_cov(Q, self.n, "Q"))
        self.R = np.ascontiguousarray(_check_cov(R, self.m, "R"))
        self.reset(np.zeros(self.n), np.eye(self.n))

    def _step(self, y, u, predict: bool) -> float:
        return linear_kf_step(self.x, self.P, u, y, self.A, self.B, self.C, self.Q, self.R, predict)


# ----------------------------------------------------------------------------------------
# Consistency.
# ----------------------------------------------------------------------------------------


def nees(x_true, x_est, P) -> np.ndarray:
    """NEES_k = e_k' P_k^-1 e_k [N] for e = x_true - x_est [N, n], P [N, n, n]."""
    e = np.asarray(x_true, float) - np.asarray(x_est, float)
    sol = np.linalg.solve(np.asarray(P, float), e[..., None])[..., 0]
    return np.einsum("ki,ki->k", e, sol)


def chi2_bounds(n: int, N: int, *, level: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the average of N independent chi-square(n) samples."""
    from scipy.stats import chi2

    a = (1.0 - level) / 2.0
    return float(chi2.ppf(a, n * N) / N), float(chi2.ppf(1.0 - a, n * N) / N)


# ----------------------------------------------------------------------------------------
# Observability along a trajectory.
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Observability:
    """The observability Gramian of a sensor set over sliding windows of a trajectory.

    t: [W] start of each window [s]; rank: [W] numerical rank of the Gramian (relative
    tolerance ``tol``); cond: [W] its condition number; crb: [W, 8] sqrt(diag(Wo^-1)),
    the standard deviation of each state estimated from one window of measurements alone
    (no prior, no process noise; inf where the Gramian is singular) in the state's units.
    """

    sensor_set: str
    window_s: float
    t: np.ndarray
    rank: np.ndarray
    cond: np.ndarray
    crb: np.ndarray

    @property
    def observable(self) -> bool:
        """Full rank (8) in every window."""
        return bool(np.all(self.rank == qm.NX))


def observability(
    sensors: SensorSet | str,
    X,
    U,
    *,
    dt: float,
    params: Params | None = None,
    window: float = 0.5,
    stride: float = 1.0,
    H=None,
    tol: float = 1e-12,
) -> Observability:
    """Gramians Wo = sum_j Phi_j' H_j' R^-1 H_j Phi_j over windows of ``window`` s every
    ``stride`` s along X [T+1, 8], U [T, 2] (Phi_j = A_j-1 ... A_k0 of the Euler model,
    H_j = dh/dx at (x_j, u_j-1)). ``H`` [T, m, 8] overrides the sensor set's Jacobians
    (for sub-sets of its channels), with R = I then."""
    sset = SensorSet(sensors) if isinstance(sensors, str) else sensors
    dt = qm.check_dt(dt)
    X = qm.as_float_array(X, "X", (qm.NX,), "states [T+1, 8]")
    U = qm.as_float_array(U, "U", (qm.NU,), "inputs [T, 2]")
    if X.ndim != 2 or U.ndim != 2 or len(X) != len(U) + 1:
        raise InputError(f"X must be [T+1, 8] and U [T, 2], got {X.shape}, {U.shape}")
    A, _ = qm.jacobians(X[:-1], U, dt=dt, params=params)
    if H is None:
        H = measurement_jacobian(sset.name, X[1:], U, params=params)
        Ri = np.linalg.inv(sset.R)
    else:
        H = np.asarray(H, dtype=float)
        Ri = np.eye(H.shape[1])
    w = max(1, round(window / dt))
    s = max(1, round(stride / dt))
    starts = list(range(0, len(U) - w + 1, s))
    ranks, conds, crbs = [], [], []
    for k0 in starts:
        Wo = np.zeros((qm.NX, qm.NX))
        Phi = np.eye(qm.NX)
        for j in range(k0, k0 + w):
            Phi = A[j] @ Phi  # y_j+1 sees x_j+1 = Phi x_k0
            HP = H[j] @ Phi
            Wo += HP.T @ Ri @ HP
        ev = np.linalg.eigvalsh(Wo)
        rank = int(np.sum(ev > tol * ev.max()))
        ranks.append(rank)
        conds.append(float(ev.max() / ev.min()) if ev.min() > 0 else float("inf"))
        if rank == qm.NX:
            crbs.append(np.sqrt(np.diag(np.linalg.inv(Wo))))
        else:
            crbs.append(np.full(qm.NX, np.inf))
    return Observability(
        sensor_set=sset.name,
        window_s=w * dt,
        t=np.array(starts) * dt,
        rank=np.array(ranks),
        cond=np.array(conds),
        crb=np.array(crbs),
    )


# ----------------------------------------------------------------------------------------
# The estimator in the closed loop.
# ----------------------------------------------------------------------------------------


class OutputFeedback:
    """Sensors and an estimator inside ``quadmj.sim.run_closed_loop``.

    ``start(x_guess, seed)`` resets both (the estimator starts at ``x_guess``, e.g. the
    optimal trajectory's first state: it does not know the perturbation); ``observe(k,
    plant, u_prev)`` measures the plant (``plant.sensor_readings()``), updates the
    estimate with the input applied since the last sample (zeros at k = 0, as the twin) and
    returns the state the controller reads; ``arrays(n)`` the records of samples 0..n-1:
    y [n, m], x_est [n, 8], est_std [n, 8] (sqrt diag P), P [n, 8, 8], nis [n].
    """

    def __init__(self, sensors, estimator, steps: int) -> None:
        self.sensors = sensors
        self.estimator = estimator
        m = sensors.set.m
        self.Y = np.full((steps + 1, m), np.nan)
        self.Xe = np.full((steps + 1, qm.NX), np.nan)
        self.P = np.full((steps + 1, qm.NX, qm.NX), np.nan)
        self.nis = np.full(steps + 1, np.nan)
        self.times = np.full(steps + 1, np.nan)
        self._u0 = np.zeros(qm.NU)
        self._imu = sensors.set.uses_imu

    def start(self, x_guess, seed: int) -> None:
        self.sensors.reset(seed)
        self._noise = self.sensors.noise_sequence(len(self.Y))  # [steps + 1, m]
        if self.estimator is not None:
            self.estimator.reset(x_guess)

    def observe(self, k: int, plant, u_prev) -> np.ndarray:
        est = self.estimator
        raw = plant.sensor_readings(
            state=self.sensors.needs_state, imu=self._imu, sensors=self.sensors.needs_sensors
        )
        u = self._u0 if u_prev is None else u_prev
        if isinstance(est, ExtendedKalmanFilter):  # one compiled call: y, the step, records
            t0 = time.perf_counter()
            consts, ints = est._packed
            est.nis = self.nis[k] = observe_step(
                raw,
                self._noise,
                k,
                consts,
                ints,
                est._G,
                est.R,
                est.z,
                est.Pz,
                u,
                not est._first,
                self.Y,
                self.Xe,
                self.P,
            )
            est._first = False
            self.times[k] = (time.perf_counter() - t0) * 1e6
            return self.Xe[k]
        y = self.sensors.G @ raw + self._noise[k]
        self.Y[k] = y
        if est is None:  # the full set: the controller reads y itself
            self.Xe[k] = y
            return self.Xe[k]
        self.Xe[k] = est.update(y, u)  # any filter with the public interface
        self.P[k] = est.P
        self.nis[k] = est.nis
        return self.Xe[k]

    def arrays(self, n: int) -> dict:
        std = np.sqrt(np.maximum(np.diagonal(self.P[:n], axis1=1, axis2=2), 0.0))
        return {
            "y": self.Y[:n],
            "x_est": self.Xe[:n],
            "est_std": std,
            "P": self.P[:n],
            "nis": self.nis[:n],
            "sensor_set": self.sensors.name,
            "sensor_channels": self.sensors.set.channels,
            "estimator": getattr(self.estimator, "name", "none"),
            "estimator_stats": {
                "step_time_us": [
                    *getattr(self.estimator, "stats", {}).get("step_time_us", []),
                    *self.times[:n][np.isfinite(self.times[:n])].tolist(),
                ]
            },
        }


def make_output_feedback(scenario, *, dt: float, params: Params | None = None) -> dict:
    """The ``sensors=`` and ``estimator=`` arguments of ``run_closed_loop`` for a
    ``quadmj.sim.Scenario`` (empty when it reads the true state)."""
    from quadmj.sensors import Sensors

    if getattr(scenario, "sensors", None) is None:
        return {}
    sset = SensorSet(scenario.sensors, noise=scenario.sensor_noise)
    estimator = None
    if scenario.estimator in ("ekf", "iekf"):
        estimator = ExtendedKalmanFilter(
            sset,
            dt=dt,
            params=params,
            process_noise=scenario.process_noise,
            iterations=IEKF_ITERATIONS if scenario.estimator == "iekf" else 1,
        )
    return {"sensors": Sensors(sset, seed=scenario.seed), "estimator": estimator}


def estimation_metrics(cl, *, after: float = 5.0, level: float = 0.95) -> dict:
    """Estimation error x_est - x of a closed loop (RMS per state over the run and after
    ``after`` s, max), NEES (mean, its two-sided ``level`` bounds for a consistent filter,
    and the verdict: consistent, conservative = below, optimistic = above), NIS (mean and
    bounds) and the estimator's step time [us]. The bounds treat the samples as independent
    (they are correlated in time), so read the verdict as a figure, not a test."""
    e = cl.x_est - cl.x
    ok = np.all(np.isfinite(e), axis=1)
    late = ok & (cl.t >= after)
    names = qm.STATE_NAMES
    out: dict = {
        "sensor_set": cl.sensor_set,
        "estimator": cl.estimator,
        "channels": list(cl.sensor_channels),
        "rms": {n: float(np.sqrt(np.mean(e[ok, i] ** 2))) for i, n in enumerate(names)},
        "rms_after": {
            "after": after,
            **{
                n: float(np.sqrt(np.mean(e[late, i] ** 2))) if late.any() else None
                for i, n in enumerate(names)
            },
        },
        "max": {n: float(np.max(np.abs(e[ok, i]))) for i, n in enumerate(names)},
    }
    if cl.estimator != "none":
        good = ok & np.all(np.isfinite(cl.P.reshape(len(cl.P), -1)), axis=1)
        values = nees(cl.x[good], cl.x_est[good], cl.P[good])
        lo, hi = chi2_bounds(qm.NX, int(good.sum()), level=level)
        mean = float(values.mean())
        verdict = (
            "consistent" if lo <= mean <= hi else ("conservative" if mean < lo else "optimistic")
        )
        m = cl.y.shape[1]
        nis = cl.nis[np.isfinite(cl.nis)]
        nlo, nhi = chi2_bounds(m, len(nis), level=level)
        times = np.asarray(cl.estimator_stats.get("step_time_us", []), dtype=float)
        out.update(
            nees={"mean": mean, "bounds": [lo, hi], "dof": qm.NX, "verdict": verdict},
            nis={"mean": float(nis.mean()), "bounds": [nlo, nhi], "dof": m},
            step_time_us={
                "p50": float(np.median(times)) if times.size else None,
                "p99": float(np.percentile(times, 99)) if times.size else None,
            },
        )
    return out
