"""Sensors: what the drone measures, read from MuJoCo by name or computed on the model.

Notation (``quadmj.model``): x [8] = [xp, yp, alpha, theta, vx, vy, w_alpha, w_theta],
u [2] = [Fs, Fd]. Every sensor set is built from 15 *raw channels* r [15]:

  r[0:2]  pos_x, pos_y   motion capture: drone position (MuJoCo world x, z) [m]
  r[2]    pitch          motion capture: drone pitch theta [rad]
  r[3]    encoder        load-hinge encoder: alpha - theta (the hinge is on the drone) [rad]
  r[4:6]  acc_x, acc_z   accelerometer: specific force in the body frame [m/s^2]
  r[6]    gyro           gyro: body rate w_theta [rad/s]
  r[7:15] the state x    a perfect state sensor (the ``full`` set: today's closed loop)

A sensor set is a matrix G [m, 15] and its measurement is y = G (r + bias + noise):

  full           y = x                                      (m = 8)
  pose+encoder   y = [xp, yp, theta, alpha]                 (m = 4; alpha = pitch + encoder)
  pose+imu       y = [xp, yp, theta, acc_x, acc_z, gyro]    (m = 6; no load sensor at all)

so that the measurement noise covariance is exactly R = G diag(sigma_r^2) G' (alpha's noise
is the sum of the pitch's and the encoder's, and correlated with theta's).

Measurement model on the analytic model (exact Jacobians, ``raw_into`` / ``raw_jac_into``):
with (dvx, dvy) = f[4:6](x, u) the drone's acceleration and s = (dvx, dvy + g) its specific
force in the world frame, the body axes are e_x = (cos theta, sin theta), e_z = (-sin
theta, cos theta) (thrust is along e_z), so

  acc_x = cos(theta) s_x + sin(theta) s_z,    acc_z = -sin(theta) s_x + cos(theta) s_z
  d acc_x/dx = cos(theta) Ac[4] + sin(theta) Ac[5] + acc_z e_theta
  d acc_z/dx = -sin(theta) Ac[4] + cos(theta) Ac[5] - acc_x e_theta    (Ac = df/dx)

(a load swing shows up in acc_x: the link's tension T pulls along the link, acc_x = T
sin(alpha - theta) / M, ~14 m/s^2 per rad at hover). The accelerometer depends on the
input u that acts while it samples: the closed loop passes the previous control u_prev.

Noise (``SensorNoise``): white Gaussian per channel, plus constant accelerometer and gyro
biases drawn once per run (seeded). Defaults: motion capture 1 mm and 1 mrad (a studio
system such as OptiTrack or Vicon), a 12-bit magnetic encoder (1 mrad), and a BMI088-class
MEMS IMU as flown on small drones (Crazyflie 2.1): noise densities ~175 ug/sqrt(Hz) and
~0.014 deg/s/sqrt(Hz) over a 50 Hz bandwidth give 0.012 m/s^2 and 1.7 mrad/s; residual
biases after a level calibration 0.02 m/s^2 (2 mg) and 0.1 deg/s (1.7 mrad/s), standard
deviations of the drawn constants. The ``full`` set uses 1 mm, 1 mrad, 5 mm/s, 5 mrad/s.

MuJoCo side (``SensorMap``): the MJCF's sensors are resolved by name once (like
``quadmj.twin.TwinMap`` for joints) and converted to the raw channels with the twin's joint
signs; ``models/quadrotor_load.xml`` has ``mocap_pos`` (framepos of the drone body),
``mocap_pitch`` and ``load_encoder`` (jointpos of theta and of the load hinge),
``imu_acc`` and ``imu_gyro`` (on the site ``imu`` at the drone's centre of mass).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import mujoco
import numba
import numpy as np

from quadmj import model as qm
from quadmj.checks import nonnegative_fields, number_mapping
from quadmj.errors import InputError
from quadmj.io import parse_pairs
from quadmj.params import Params
from quadmj.twin import TwinMap

__all__ = [
    "CHANNELS",
    "DEFAULT_SENSOR_NAMES",
    "NR",
    "RAW_CHANNELS",
    "SENSOR_SETS",
    "SensorMap",
    "SensorNoise",
    "SensorSet",
    "Sensors",
    "check_sensor_set",
    "measurement",
    "measurement_jacobian",
    "raw_channels",
]

RAW_CHANNELS = (
    "pos_x",
    "pos_y",
    "pitch",
    "encoder",
    "acc_x",
    "acc_z",
    "gyro",
    *(f"state_{n}" for n in qm.STATE_NAMES),
)
NR = len(RAW_CHANNELS)  # 15
_NPHYS = 7  # physical sensor channels; the rest is the perfect state sensor

#: Sensor set -> names of its measurement channels (in the order of y).
CHANNELS: dict[str, tuple[str, ...]] = {
    "full": qm.STATE_NAMES,
    "pose+encoder": ("xp", "yp", "theta", "alpha"),
    "pose+imu": ("xp", "yp", "theta", "acc_x", "acc_z", "gyro"),
}
SENSOR_SETS = tuple(CHANNELS)
CHANNEL_UNITS = {
    "xp": "m",
    "yp": "m",
    "alpha": "rad",
    "theta": "rad",
    "vx": "m/s",
    "vy": "m/s",
    "w_alpha": "rad/s",
    "w_theta": "rad/s",
    "acc_x": "m/s^2",
    "acc_z": "m/s^2",
    "gyro": "rad/s",
}

#: Role -> MJCF sensor name in the shipped twin.
DEFAULT_SENSOR_NAMES = {
    "position": "mocap_pos",
    "pitch": "mocap_pitch",
    "encoder": "load_encoder",
    "accelerometer": "imu_acc",
    "gyro": "imu_gyro",
}


def check_sensor_set(name) -> str:
    """``name`` if it is a sensor set (``SENSOR_SETS``), else InputError."""
    if not isinstance(name, str) or name not in CHANNELS:
        raise InputError(f"sensor set must be one of {', '.join(SENSOR_SETS)}, got {name!r}")
    return name


def _selection(name: str) -> np.ndarray:
    """G [m, 15] of a sensor set (see the module docstring)."""
    name = check_sensor_set(name)
    if name == "full":
        G = np.zeros((qm.NX, NR))
        G[:, _NPHYS:] = np.eye(qm.NX)
        return G
    rows = {"xp": (0,), "yp": (1,), "theta": (2,), "alpha": (2, 3)}
    rows.update({"acc_x": (4,), "acc_z": (5,), "gyro": (6,)})
    G = np.zeros((len(CHANNELS[name]), NR))
    for i, ch in enumerate(CHANNELS[name]):
        G[i, list(rows[ch])] = 1.0
    return G


# ----------------------------------------------------------------------------------------
# Noise.
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the sensor noise (see the module docstring for the sources).

    position [m], pitch [rad], encoder [rad], accel [m/s^2], gyro [rad/s]: white noise per
    sample; accel_bias [m/s^2] (each body axis), gyro_bias [rad/s]: std of the constant
    biases drawn once per run; velocity [m/s], rate [rad/s]: the ``full`` set's velocity
    channels (its positions and angles use position and pitch).
    """

    position: float = 1e-3
    pitch: float = 1e-3
    encoder: float = 1e-3
    accel: float = 0.012
    gyro: float = 1.7e-3
    accel_bias: float = 0.02
    gyro_bias: float = 1.7e-3
    velocity: float = 5e-3
    rate: float = 5e-3

    def __post_init__(self) -> None:
        nonnegative_fields(self, "sensor noise")

    @classmethod
    def parse(cls, spec: str | Mapping[str, float] | SensorNoise | None) -> SensorNoise:
        """``"position=0.002,gyro=0"`` (or a mapping, or None for the defaults) ->
        SensorNoise; ``"scale=2"`` multiplies every default (``"off"``: no noise)."""
        if isinstance(spec, SensorNoise):
            return spec
        if spec is None:
            return cls()
        if isinstance(spec, str):
            if spec.strip().lower() == "off":
                return cls().scaled(0.0)
            spec = parse_pairs(spec, "sensor noise")
        values = number_mapping(spec, "sensor noise", ("scale", *cls.__dataclass_fields__))
        base = cls()
        if "scale" in values:
            scale = values.pop("scale")
            if not math.isfinite(scale) or scale < 0:
                raise InputError(f"sensor noise scale must be a finite number >= 0, got {scale}")
            base = base.scaled(scale)
        return dataclasses.replace(base, **values)

    def scaled(self, factor: float) -> SensorNoise:
        return SensorNoise(**{k: v * factor for k, v in dataclasses.asdict(self).items()})

    def raw_std(self) -> np.ndarray:
        """White-noise std of each raw channel [15]."""
        mocap = [self.position, self.position, self.pitch, self.encoder]
        imu = [self.accel, self.accel, self.gyro]
        state = [self.position, self.position, self.pitch, self.pitch]
        rates = [self.velocity, self.velocity, self.rate, self.rate]
        return np.array([*mocap, *imu, *state, *rates])

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------------------
# Measurement model on the analytic model (compiled kernels).
# ----------------------------------------------------------------------------------------

_jit = numba.njit(cache=True, nogil=True)


@_jit
def raw_into(x, u, p, f, out):
    """out[15] = the raw channels at (x, u); f[8] is scratch (receives f(x, u))."""
    qm.f_into(x, u, p, f)
    g = p[3]
    st, ct = np.sin(x[3]), np.cos(x[3])
    sx, sz = f[4], f[5] + g
    out[0] = x[0]
    out[1] = x[1]
    out[2] = x[3]
    out[3] = x[2] - x[3]
    out[4] = ct * sx + st * sz
    out[5] = -st * sx + ct * sz
    out[6] = x[7]
    for i in range(8):
        out[7 + i] = x[i]


@_jit
def raw_jac_into(x, u, p, f, Ac, Bc, out):
    """out[15, 8] = d raw / dx at (x, u); f[8], Ac[8, 8], Bc[8, 2] are scratch."""
    qm.f_into(x, u, p, f)
    qm.continuous_jacobians_into(x, u, p, Ac, Bc)
    g = p[3]
    st, ct = np.sin(x[3]), np.cos(x[3])
    sx, sz = f[4], f[5] + g
    ax = ct * sx + st * sz
    az = -st * sx + ct * sz
    for i in range(15):
        for j in range(8):
            out[i, j] = 0.0
    out[0, 0] = 1.0
    out[1, 1] = 1.0
    out[2, 3] = 1.0
    out[3, 2] = 1.0
    out[3, 3] = -1.0
    for j in range(8):
        out[4, j] = ct * Ac[4, j] + st * Ac[5, j]
        out[5, j] = -st * Ac[4, j] + ct * Ac[5, j]
    out[4, 3] += az
    out[5, 3] -= ax
    out[6, 7] = 1.0
    for i in range(8):
        out[7 + i, i] = 1.0


@_jit
def h_into(x, u, p, G, f, raw, out):
    """out[m] = G raw(x, u) (G [m, 15]); f[8], raw[15] scratch."""
    raw_into(x, u, p, f, raw)
    for i in range(G.shape[0]):
        acc = 0.0
        for j in range(15):
            acc += G[i, j] * raw[j]
        out[i] = acc


@_jit
def H_into(x, u, p, G, f, Ac, Bc, Hraw, out):
    """out[m, 8] = G d raw / dx; scratch f[8], Ac[8, 8], Bc[8, 2], Hraw[15, 8]."""
    raw_jac_into(x, u, p, f, Ac, Bc, Hraw)
    for i in range(G.shape[0]):
        for j in range(8):
            acc = 0.0
            for k in range(15):
                acc += G[i, k] * Hraw[k, j]
            out[i, j] = acc


def raw_channels(x, u, *, params: Params | None = None) -> np.ndarray:
    """The raw channels [..., 15] at x [..., 8], u [..., 2] (the analytic model)."""
    X, U, lead = qm._states_inputs(x, u)
    p = (params or Params()).as_array()
    out = np.empty((len(X), NR))
    f = np.empty(qm.NX)
    for k in range(len(X)):
        raw_into(X[k], U[k], p, f, out[k])
    return out.reshape(*lead, NR)


def measurement(sensor_set: str, x, u, *, params: Params | None = None) -> np.ndarray:
    """h(x, u) [..., m] of a sensor set on the analytic model (no noise)."""
    return raw_channels(x, u, params=params) @ _selection(sensor_set).T


def measurement_jacobian(sensor_set: str, x, u, *, params: Params | None = None) -> np.ndarray:
    """dh/dx [..., m, 8] of a sensor set at x [..., 8], u [..., 2] (exact)."""
    X, U, lead = qm._states_inputs(x, u)
    G = _selection(sensor_set)
    p = (params or Params()).as_array()
    out = np.empty((len(X), G.shape[0], qm.NX))
    f, Ac, Bc, Hraw = np.empty(8), np.empty((8, 8)), np.empty((8, 2)), np.empty((NR, 8))
    for k in range(len(X)):
        H_into(X[k], U[k], p, G, f, Ac, Bc, Hraw, out[k])
    return out.reshape(*lead, G.shape[0], qm.NX)


# ----------------------------------------------------------------------------------------
# A sensor set with its noise: what the closed loop measures.
# ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SensorSet:
    """A named sensor set with its noise. G [m, 15]; R [m, m] = G diag(raw_std^2) G'."""

    name: str = "pose+encoder"
    noise: SensorNoise = dataclasses.field(default_factory=SensorNoise)

    def __post_init__(self) -> None:
        check_sensor_set(self.name)
        object.__setattr__(self, "noise", SensorNoise.parse(self.noise))

    @property
    def channels(self) -> tuple[str, ...]:
        return CHANNELS[self.name]

    @property
    def m(self) -> int:
        return len(self.channels)

    @property
    def G(self) -> np.ndarray:
        return _selection(self.name)

    @property
    def R(self) -> np.ndarray:
        """Covariance of the white measurement noise [m, m] (biases not included)."""
        G = self.G
        return (G * self.noise.raw_std() ** 2) @ G.T

    @property
    def uses_imu(self) -> bool:
        return bool(np.any(self.G[:, 4:7]))


class Sensors:
    """Measurements of a plant through a ``SensorSet``, noisy and biased, seeded.

    ``reset(seed)`` draws new biases (accelerometer [2], gyro) and restarts the noise;
    ``measure(raw) -> y [m]`` from the plant's clean raw channels r [15].
    """

    def __init__(self, sensor_set: SensorSet | str, *, seed: int = 0) -> None:
        if isinstance(sensor_set, str):
            sensor_set = SensorSet(sensor_set)
        if not isinstance(sensor_set, SensorSet):
            raise InputError(f"sensors must be a SensorSet or a set name, got {sensor_set!r}")
        self.set = sensor_set
        self.name = sensor_set.name
        self.G = sensor_set.G
        self.needs_state = bool(np.any(self.G[:, _NPHYS:]))  # only the full set
        #: whether any physical sensor (mocap, encoder, IMU) is read: the full set reads
        #: only the state, so the plant need not run its sensor stage
        self.needs_sensors = bool(np.any(self.G[:, :_NPHYS]))
        self.std = sensor_set.noise.raw_std()
        self.reset(seed)

    def reset(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        nz = self.set.noise
        self.bias = np.zeros(NR)
        self.bias[4:6] = nz.accel_bias * self.rng.standard_normal(2)
        self.bias[6] = nz.gyro_bias * self.rng.standard_normal()
        self._Gb = self.G @ self.bias
        self._Gstd = self.G * self.std

    def measure(self, raw: np.ndarray) -> np.ndarray:
        """y = G (raw + bias + noise) [m]."""
        return self.G @ raw + self._Gb + self._Gstd @ self.rng.standard_normal(NR)

    def noise_sequence(self, n: int) -> np.ndarray:
        """The next n samples' G (bias + noise) [n, m] at once (the same draws as n calls
        of ``measure``): y_k = G raw_k + noise_sequence(n)[k]."""
        return self._Gb + self.rng.standard_normal((n, NR)) @ self._Gstd.T


# ----------------------------------------------------------------------------------------
# MuJoCo: the MJCF's sensors by name.
# ----------------------------------------------------------------------------------------


@_jit
def _read_into(sd, idx, lin, out):
    """out[0:7] = the physical raw channels from sensordata (``SensorMap.read``), the
    state channels out[7:15] = 0. idx = [position, pitch, encoder, accelerometer, gyro]
    addresses; lin = [s_theta, r0_theta, s_alpha, s_alpha_theta, r0_alpha] (twin.T, r0)."""
    p, pt, en, a, g = idx[0], idx[1], idx[2], idx[3], idx[4]
    q_th, q_a = sd[pt], sd[en]
    theta = lin[0] * q_th + lin[1]
    alpha = lin[2] * q_a + lin[3] * q_th + lin[4]
    out[0] = sd[p]
    out[1] = sd[p + 2]
    out[2] = theta
    out[3] = alpha - theta
    out[4] = sd[a]
    out[5] = sd[a + 2]
    out[6] = -sd[g + 1]  # the gyro: the body turns about -y by +theta
    for i in range(7, 15):
        out[i] = 0.0


_SENSOR_TYPES = {
    "position": mujoco.mjtSensor.mjSENS_FRAMEPOS,
    "pitch": mujoco.mjtSensor.mjSENS_JOINTPOS,
    "encoder": mujoco.mjtSensor.mjSENS_JOINTPOS,
    "accelerometer": mujoco.mjtSensor.mjSENS_ACCELEROMETER,
    "gyro": mujoco.mjtSensor.mjSENS_GYRO,
}


class SensorMap:
    """Addresses of the MJCF's sensors in ``MjData.sensordata`` (resolved once by name),
    and their conversion to the raw channels (``read``).

    ``names``: role -> MJCF sensor name (default ``DEFAULT_SENSOR_NAMES``). The position
    sensor must read the drone body's frame, the joint sensors the twin's theta and load
    joints, and the IMU sensors a site on the drone at its centre of mass, aligned with it.
    """

    def __init__(
        self, model: mujoco.MjModel, twin: TwinMap, *, names: Mapping[str, str] | None = None
    ) -> None:
        names = dict(DEFAULT_SENSOR_NAMES if names is None else names)
        if sorted(names) != sorted(DEFAULT_SENSOR_NAMES):
            raise InputError(
                f"sensor names must map exactly {sorted(DEFAULT_SENSOR_NAMES)}, got {names}"
            )
        present = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, i) or f"#{i}"
            for i in range(model.nsensor)
        ]
        self.adr: dict[str, int] = {}
        for role, name in names.items():
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if sid < 0:
                raise InputError(
                    f"the model has no sensor named {name!r} ({role}); it has: "
                    f"{', '.join(present) or 'none'}. Output feedback needs sensors "
                    f"{list(DEFAULT_SENSOR_NAMES.values())} (see models/quadrotor_load.xml)"
                )
            want = _SENSOR_TYPES[role]
            if model.sensor_type[sid] != want:
                got = mujoco.mjtSensor(model.sensor_type[sid]).name
                raise InputError(f"sensor {name!r} ({role}) must be a {want.name}, got {got}")
            self._check_object(model, twin, role, name, sid)
            self.adr[role] = int(model.sensor_adr[sid])
        self.twin = twin
        a = self.adr
        self._pos, self._pitch, self._enc = a["position"], a["pitch"], a["encoder"]
        self._acc, self._gyro = a["accelerometer"], a["gyro"]
        # theta = s_t q_theta + r0_t; alpha = s_a q_alpha + s_at q_theta + r0_a (twin.T, r0)
        lin = (twin.T[3, 3], twin.r0[3], twin.T[2, 2], twin.T[2, 3], twin.r0[2])
        self._lin_arr = np.array(lin, dtype=np.float64)
        self._idx = np.array(
            [self._pos, self._pitch, self._enc, self._acc, self._gyro], dtype=np.int64
        )

    @staticmethod
    def _check_object(model, twin: TwinMap, role: str, name: str, sid: int) -> None:
        objtype, objid = model.sensor_objtype[sid], model.sensor_objid[sid]
        if role in ("pitch", "encoder"):
            joint = twin.joint_ids[3 if role == "pitch" else 2]
            if objid != joint:
                raise InputError(f"sensor {name!r} ({role}) must read the joint {joint}")
            return
        if role == "position":
            if objtype != mujoco.mjtObj.mjOBJ_XBODY or objid != twin.drone_body:
                raise InputError(
                    f"sensor {name!r} (position) must be a framepos of the drone body "
                    "(objtype='xbody' objname='drone')"
                )
            return
        if objtype != mujoco.mjtObj.mjOBJ_SITE or model.site_bodyid[objid] != twin.drone_body:
            raise InputError(f"sensor {name!r} ({role}) must sit on a site of the drone body")
        if np.linalg.norm(model.site_pos[objid]) > 1e-9 or not np.allclose(
            np.abs(model.site_quat[objid]), [1, 0, 0, 0]
        ):
            raise InputError(
                f"sensor {name!r} ({role}) must sit at the drone's centre of mass, aligned "
                f"with the body (site pos 0 0 0, no rotation)"
            )

    def read(
        self, data: mujoco.MjData, out: np.ndarray | None = None, *, state: bool = True
    ) -> np.ndarray:
        """The raw channels r [15] from ``data.sensordata`` and the state (call
        ``mj_forward`` first so that the sensors see the current state); ``state=False``
        leaves the state channels at 0 (for the sets that do not read them: faster)."""
        out = np.empty(NR) if out is None else out
        _read_into(data.sensordata, self._idx, self._lin_arr, out)
        if state:
            out[_NPHYS:] = self.twin.state(data)
        return out
