"""Sensors: MuJoCo's sensordata by name vs the analytic measurement model, noise, errors."""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest
from conftest import random_states

from quadmj import sensors as S
from quadmj.errors import InputError
from quadmj.twin import TwinMap, default_model_path, load_model


def _forward(model, x, u):
    tw = TwinMap(model)
    data = mujoco.MjData(model)
    tw.set_state(data, x)
    tw.set_input(data, u)
    mujoco.mj_forward(model, data)
    return tw, data


def test_mujoco_sensors_match_the_analytic_measurement_model(rng):
    from quadmj.params import Params
    from quadmj.rotors import clip_rotors

    model = load_model()
    X, U = random_states(rng, 40)
    U = np.array([clip_rotors(u, Params().rotor_max) for u in U])  # MuJoCo clamps ctrl
    for x, u in zip(X, U):
        tw, data = _forward(model, x, u)
        raw = S.SensorMap(model, tw).read(data)
        ref = S.raw_channels(x, u)
        # The accelerometer is MuJoCo's own (cacc after mj_forward) vs the analytic f.
        np.testing.assert_allclose(raw, ref, rtol=1e-7, atol=1e-8)


def test_accelerometer_reads_gravity_at_rest_and_load_swing_on_x():
    model = load_model()
    hover = np.array([0.667, 0.0])
    x = np.zeros(8)
    tw, data = _forward(model, x, [0.0, 0.0])
    raw = S.SensorMap(model, tw).read(data)
    # Free fall of the whole system with no thrust: the drone's specific force is zero.
    assert abs(raw[4]) < 1e-9 and abs(raw[5]) < 1e-9
    x[2] = 0.1  # load swung: the link's tension pulls the drone along +body x
    tw, data = _forward(model, x, hover)
    raw = S.SensorMap(model, tw).read(data)
    assert raw[4] > 1.0  # ~ m g sin(0.1) / M = 1.4 m/s^2
    np.testing.assert_allclose(raw[4], S.raw_channels(x, hover)[4], rtol=1e-7)


@pytest.mark.parametrize("name", S.SENSOR_SETS)
def test_measurement_jacobian_matches_finite_differences(rng, name):
    X, U = random_states(rng, 20)
    H = S.measurement_jacobian(name, X, U)
    eps = 1e-6
    for k in range(len(X)):
        Hf = np.column_stack(
            [
                (
                    S.measurement(name, X[k] + eps * e, U[k])
                    - S.measurement(name, X[k] - eps * e, U[k])
                )
                / (2 * eps)
                for e in np.eye(8)
            ]
        )
        np.testing.assert_allclose(H[k], Hf, atol=2e-6 * (1 + np.abs(Hf).max()))


def _mjcf_with_sensors(block: str) -> str:
    text = default_model_path().read_text()
    return re.sub(r"<sensor>.*</sensor>", block, text, flags=re.S)


def test_sensors_are_read_by_name_whatever_their_order(rng):
    shuffled = _mjcf_with_sensors(
        """<sensor>
    <jointvel name="extra_first" joint="xp"/>
    <gyro name="imu_gyro" site="imu"/>
    <jointpos name="load_encoder" joint="alpha"/>
    <framequat name="extra_quat" objtype="xbody" objname="drone"/>
    <accelerometer name="imu_acc" site="imu"/>
    <jointpos name="mocap_pitch" joint="theta"/>
    <framepos name="mocap_pos" objtype="xbody" objname="drone"/>
  </sensor>"""
    )
    other = mujoco.MjModel.from_xml_string(shuffled)
    base = load_model()
    assert list(other.sensor_adr) != list(base.sensor_adr[: other.nsensor])
    X, U = random_states(rng, 5)
    for x, u in zip(X, U):
        a = S.SensorMap(base, (tw := _forward(base, x, u))[0]).read(tw[1])
        b = S.SensorMap(other, (tw2 := _forward(other, x, u))[0]).read(tw2[1])
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


def test_missing_or_wrong_sensors_are_input_errors():
    missing = mujoco.MjModel.from_xml_string(
        _mjcf_with_sensors('<sensor><gyro name="imu_gyro" site="imu"/></sensor>')
    )
    with pytest.raises(InputError, match="no sensor named 'mocap_pos'"):
        S.SensorMap(missing, TwinMap(missing))
    wrong = mujoco.MjModel.from_xml_string(
        _mjcf_with_sensors(
            """<sensor>
    <framepos name="mocap_pos" objtype="xbody" objname="drone"/>
    <jointpos name="mocap_pitch" joint="alpha"/>
    <jointpos name="load_encoder" joint="alpha"/>
    <accelerometer name="imu_acc" site="imu"/>
    <gyro name="imu_gyro" site="imu"/>
  </sensor>"""
        )
    )
    with pytest.raises(InputError, match="mocap_pitch"):
        S.SensorMap(wrong, TwinMap(wrong))
    offset = mujoco.MjModel.from_xml_string(
        _mjcf_with_sensors(
            """<sensor>
    <framepos name="mocap_pos" objtype="xbody" objname="drone"/>
    <jointpos name="mocap_pitch" joint="theta"/>
    <jointpos name="load_encoder" joint="alpha"/>
    <accelerometer name="imu_acc" site="rotor_left"/>
    <gyro name="imu_gyro" site="imu"/>
  </sensor>"""
        )
    )
    with pytest.raises(InputError, match="centre of mass"):
        S.SensorMap(offset, TwinMap(offset))


def test_bad_sensor_set_and_noise_are_input_errors():
    with pytest.raises(InputError, match="sensor set must be one of"):
        S.check_sensor_set("pose+lidar")
    with pytest.raises(InputError, match="sensor set"):
        S.SensorSet("")
    with pytest.raises(InputError, match="unknown sensor noise 'positon'"):
        S.SensorNoise.parse("positon=0.001")
    with pytest.raises(InputError, match=">= 0"):
        S.SensorNoise.parse("gyro=-1")
    with pytest.raises(InputError, match="must be a number"):
        S.SensorNoise.parse("gyro=abc")
    with pytest.raises(InputError, match="NAME=VALUE"):
        S.SensorNoise.parse("gyro")
    with pytest.raises(InputError, match="finite"):
        S.SensorNoise(position=float("nan"))
    assert S.SensorNoise.parse("scale=2").position == pytest.approx(2e-3)
    assert S.SensorNoise.parse("off").raw_std().max() == 0.0


def test_noise_matches_its_covariance_and_biases_are_constant_and_seeded():
    sset = S.SensorSet("pose+encoder", noise=S.SensorNoise(position=0.002, encoder=0.003))
    sens = S.Sensors(sset, seed=3)
    raw = np.zeros(S.NR)
    Y = np.array([sens.measure(raw) for _ in range(20000)])
    cov = np.cov(Y.T)
    # alpha = pitch + encoder: var 1e-6 + 9e-6, correlated with theta by the pitch's 1e-6.
    np.testing.assert_allclose(cov, sset.R, atol=4 * sset.R.max() / np.sqrt(20000) * 2)
    assert sset.R[2, 3] == pytest.approx(1e-6) and sset.R[3, 3] == pytest.approx(1e-5)
    imu = S.Sensors("pose+imu", seed=5)
    Yi = np.array([imu.measure(raw) for _ in range(4000)])
    bias = imu.G @ imu.bias
    np.testing.assert_allclose(Yi.mean(0), bias, atol=4 * 0.012 / np.sqrt(4000))
    assert np.all(np.abs(bias[3:]) > 0)  # IMU channels biased, pose not
    assert np.all(bias[:3] == 0)
    again = S.Sensors("pose+imu", seed=5)
    np.testing.assert_array_equal(again.bias, imu.bias)
    assert not np.array_equal(S.Sensors("pose+imu", seed=6).bias, imu.bias)


def test_noise_sequence_equals_successive_measurements():
    a, b = S.Sensors("pose+imu", seed=3), S.Sensors("pose+imu", seed=3)
    raw = np.linspace(-1.0, 2.0, S.NR)
    one_by_one = np.array([a.measure(raw) for _ in range(7)])
    at_once = b.G @ raw + b.noise_sequence(7)
    np.testing.assert_allclose(at_once, one_by_one, rtol=0, atol=1e-14)
