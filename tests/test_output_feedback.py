"""Output feedback in the closed loop: plants' sensors, run_closed_loop's hook, CLI, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadmj import estimation as E
from quadmj import sensors as S
from quadmj.cli import main
from quadmj.errors import InputError
from quadmj.params import Params
from quadmj.sim import ModelPlant, MujocoPlant, Scenario, run_closed_loop

DT = 0.01


def test_model_plant_readings_equal_the_twin_sensors_on_a_common_state():
    """ModelPlant computes h analytically; MujocoPlant reads sensordata (mj_forward after
    the step): the same state and input give the same channels."""
    x = np.array([0.2, -0.1, 0.25, 0.1, 0.3, -0.2, 1.0, -0.5])
    u = np.array([0.8, 0.01])
    mj, mo = MujocoPlant(dt=DT), ModelPlant(dt=DT)
    for plant in (mj, mo):
        plant.reset(x)
    np.testing.assert_allclose(mj.sensor_readings(), mo.sensor_readings(), atol=1e-8)
    mj.step(u)
    mo.reset(mj.state())
    mo.u_last = u  # the model plant's readings use the last applied input
    np.testing.assert_allclose(mj.sensor_readings(), mo.sensor_readings(), rtol=1e-7, atol=1e-7)


class _Hover:
    name = "hover-pd"

    def reset(self):
        self.stats = {}

    def __call__(self, t, x):  # a crude PD hold about the origin, reading x as given
        return np.array(
            [
                Params().hover_thrust - 0.3 * x[1] - 0.2 * x[5],
                -0.02 * x[3] - 0.004 * x[7] + 0.002 * x[0] + 0.003 * x[4],
            ]
        )


@pytest.mark.parametrize("name", ["pose+encoder", "pose+imu"])
def test_closed_loop_hook_feeds_the_estimate_to_the_controller(name):
    plant = ModelPlant(dt=DT)
    sens = S.Sensors(name, seed=2)
    ekf = E.ExtendedKalmanFilter(name, dt=DT, process_noise=E.ProcessNoise(accel_model=0.0))
    x_opt = np.zeros((201, 8))
    cl = run_closed_loop(
        plant,
        _Hover(),
        x0=np.array([0.01, 0.0, 0.1, 0.05, 0, 0, 0, 0]),
        x_opt=x_opt,
        u_opt=np.tile([Params().hover_thrust, 0.0], (200, 1)),
        sensors=sens,
        estimator=ekf,
    )
    assert cl.status == "ok" and cl.x_est.shape == (201, 8) and cl.y.shape == (201, sens.set.m)
    np.testing.assert_array_equal(cl.x_meas, cl.x_est)  # the controller read the estimate
    assert cl.x_est[0, 2] == pytest.approx(0.1, abs=0.01) or name == "pose+imu"
    assert np.max(np.abs(cl.x_est[100:] - cl.x[100:])[:, :4]) < 5e-3
    m = E.estimation_metrics(cl)
    assert m["rms"]["xp"] < 2e-3 and m["nees"]["dof"] == 8 and len(m["nees"]["bounds"]) == 2
    # The measurements are what the sensors gave: pose channels = true pose + mm noise.
    np.testing.assert_allclose(cl.y[:, :2], cl.x[:, :2], atol=6e-3)


def test_scenario_validates_output_feedback():
    assert Scenario(sensors="pose+imu").sensors == "pose+imu"
    assert Scenario().sensors is None and "sensors" not in Scenario().describe()
    with pytest.raises(InputError, match="sensor set must be one of"):
        Scenario(sensors="gps")
    with pytest.raises(InputError, match="needs an estimator"):
        Scenario(sensors="pose+encoder", estimator="none")
    with pytest.raises(InputError, match="estimator must be one of"):
        Scenario(sensors="full", estimator="ukf")
    with pytest.raises(InputError, match="unknown sensor noise"):
        Scenario(sensors="full", sensor_noise="lidar=1")
    with pytest.raises(InputError, match="process noise"):
        Scenario(sensors="full", process_noise="accel_x=-2")


def test_cli_choices_are_the_library_names():
    import argparse

    from quadmj.cli import _build_parser

    sub = next(a for a in _build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    track = sub.choices["track"]
    opts = {a.dest: a for a in track._actions}
    assert tuple(opts["sensors"].choices) == S.SENSOR_SETS
    assert tuple(opts["estimator"].choices) == E.ESTIMATORS


@pytest.mark.parametrize(
    "args, message",
    [
        (["--sensors", "lidar"], "invalid choice"),
        (["--sensors", "pose+imu", "--estimator", "none"], "needs an estimator"),
        (["--sensors", "full", "--sensor-noise", "gyro=-1"], ">= 0"),
        (["--sensors", "full", "--sensor-noise", "gyro"], "NAME=VALUE"),
        (["--sensors", "pose+encoder", "--process-noise", "wind=1"], "unknown process noise"),
    ],
)
def test_cli_bad_output_feedback_exits_2(tmp_path, capsys, args, message):
    code = main(["track", "--task", "2", "--no-video", "--out", str(tmp_path / "o"), *args])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # validated before any output


def test_cli_track_with_sensors_writes_estimates(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "track",
            "--task",
            "2",
            "--sensors",
            "pose+encoder",
            "--no-video",
            "--no-ics",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0  # tracked: within 5 mm over the last 5 s, from the estimate
    with np.load(out / "closed_loop.npz") as z:
        assert z["x_est"].shape == z["x"].shape
        assert z["y"].shape == (len(z["t"]), 4)
        assert list(z["sensor_channels"]) == ["xp", "yp", "theta", "alpha"]
        assert str(z["sensor_set"]) == "pose+encoder"
        assert np.all(np.isfinite(z["x_est"]))
    summary = json.loads((out / "summary.json").read_text())
    est = summary["estimation"]
    assert summary["sensors"] == "pose+encoder" and est["estimator"] == "ekf"
    assert set(est["rms"]) == set(S.CHANNELS["full"])
    assert est["nees"]["verdict"] in ("consistent", "conservative", "optimistic")
    assert (out / "estimation.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def lqr_prepared():
    from quadmj.runs import TrackSettings, prepare
    from quadmj.tasks import get_task

    return prepare(get_task("2"), TrackSettings(controller="lqr", ics=()))


@pytest.mark.parametrize(
    "mismatch",
    ["", "load_mass=1.6", "drone_mass=0.8", "actuator_lag=0.03", "air_density=1.204,wind=3"],
)
def test_pose_encoder_lqr_is_tracked_on_envelope_corners(lqr_prepared, mismatch):
    """The goal of #13 on some corners of #8's envelope: task 2 from alpha0 = 0.3,
    theta0 = 0.25, default sensor noise, EKF: tracked (5 mm over the last 5 s)."""
    from quadmj.runs import simulate
    from quadmj.variants import Mismatch

    sc = Scenario(mismatch=Mismatch.parse(mismatch), sensors="pose+encoder")
    res = simulate(lqr_prepared, sc)
    assert res.verdict.verdict == "tracked", (res.verdict.reasons, res.closed_loop.message)
    assert res.metrics["estimation"]["rms_after"]["alpha"] < 3e-3


def test_pose_imu_needs_the_accelerometer_model_error(lqr_prepared):
    """With a load half as heavy, the accelerometer's model (tension m g) is off by ~7
    m/s^2: trusted at its white noise it drives the loop unstable; with the default
    accel_model = 1 m/s^2 in the filter's R the run is tracked."""
    from quadmj.runs import simulate
    from quadmj.variants import Mismatch

    mm = Mismatch(load_mass=0.5)
    good = simulate(lqr_prepared, Scenario(mismatch=mm, sensors="pose+imu"))
    assert good.verdict.verdict == "tracked", good.verdict.reasons
    trusting = Scenario(mismatch=mm, sensors="pose+imu", process_noise="accel_model=0")
    bad = simulate(lqr_prepared, trusting)
    assert bad.verdict.verdict != "tracked"


def test_position_stage_readings_equal_mj_forward_for_pose_channels():
    plant = MujocoPlant(dt=DT)
    plant.reset(np.array([0.1, 0.2, 0.3, 0.1, 0.5, 0.2, 1.0, 0.5]))
    plant.step(np.array([0.7, 0.01]))
    fast = plant.sensor_readings(imu=False)
    full = plant.sensor_readings()
    np.testing.assert_array_equal(fast[:4], full[:4])  # mocap and encoder
    np.testing.assert_array_equal(fast[7:], full[7:])  # the state


@pytest.mark.parametrize("name", ["pose+encoder", "pose+imu", "full"])
def test_the_loops_fused_filter_step_equals_the_public_update(name):
    """run_closed_loop calls one compiled function per step; replaying its measurements
    through ExtendedKalmanFilter.update gives the same estimates and covariances."""
    plant = MujocoPlant(dt=DT)
    x_opt = np.zeros((81, 8))
    u_opt = np.tile([Params().hover_thrust, 0.0], (80, 1))
    cl = run_closed_loop(
        plant,
        _Hover(),
        x0=np.array([0.01, 0.0, 0.2, 0.05, 0, 0, 0, 0]),
        x_opt=x_opt,
        u_opt=u_opt,
        sensors=S.Sensors(name, seed=4),
        estimator=E.ExtendedKalmanFilter(name, dt=DT),
    )
    ekf = E.ExtendedKalmanFilter(name, dt=DT)
    ekf.reset(x_opt[0])
    for k in range(len(cl.t)):
        x = ekf.update(cl.y[k], cl.u[k - 1] if k else np.zeros(2))
        np.testing.assert_allclose(cl.x_est[k], x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cl.P[k], ekf.P, rtol=1e-12, atol=1e-15)


def test_the_disturbance_state_removes_the_estimated_offset(lqr_prepared):
    """A load x1.6 with pose+encoder: without the filter's disturbance state the estimate
    is biased and the integral action holds the wrong position (offset, ~8 mm); with it
    the run is tracked."""
    from quadmj.runs import make_controller, make_plant
    from quadmj.variants import Mismatch
    from quadmj.verdict import judge

    prep, task = lqr_prepared, lqr_prepared.task
    sc = Scenario(mismatch=Mismatch(load_mass=1.6), sensors="pose+encoder")
    verdicts = []
    for disturbance in (False, True):
        plant = make_plant(prep.settings, dt=task.dt, params=task.params, scenario=sc)
        cl = run_closed_loop(
            plant,
            make_controller(prep.settings, prep.design),
            x0=sc.initial_state(prep.optimization.x[0]),
            x_opt=prep.optimization.x,
            u_opt=prep.optimization.u,
            sensors=S.Sensors("pose+encoder", seed=0),
            estimator=E.ExtendedKalmanFilter("pose+encoder", dt=DT, disturbance=disturbance),
        )
        verdicts.append(judge(cl).verdict)
    assert verdicts == ["offset", "tracked"]
