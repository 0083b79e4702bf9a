"""Plants, scenarios and the closed-loop runner."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from quadmj import model
from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.metrics import tracking_metrics
from quadmj.sim import ModelPlant, MujocoPlant, Scenario, parse_perturbation, run_closed_loop
from quadmj.variants import AIR_DENSITY, Mismatch


class _Hold:
    """Open loop: applies a fixed input sequence."""

    name = "hold"

    def __init__(self, U):
        self.U = U

    def reset(self):
        pass

    def __call__(self, t, x):
        return self.U[t]


def test_model_plant_is_the_euler_rollout(rng):
    U = np.column_stack([0.7 + 0.05 * rng.normal(size=30), 0.001 * rng.normal(size=30)])
    x0 = np.r_[0, 0, 0.2, 0.1, 0, 0, 0, 0]
    cl = run_closed_loop(
        ModelPlant(dt=0.01), _Hold(U), x0=x0, x_opt=np.zeros((31, 8)), u_opt=np.zeros((30, 2))
    )
    np.testing.assert_array_equal(cl.x, model.rollout(x0, U, dt=0.01))


def test_mujoco_plant_hovers_and_follows_the_model_closely():
    x, u = hover(1.0, 0.5)
    plant = MujocoPlant(dt=0.01)
    assert plant.substeps == 2
    cl = run_closed_loop(
        plant,
        _Hold(np.tile(u, (100, 1))),
        x0=x,
        x_opt=np.tile(x, (101, 1)),
        u_opt=np.tile(u, (100, 1)),
    )
    assert np.max(np.abs(cl.error)) < 1e-12


def test_mujoco_plant_rejects_a_non_multiple_control_period():
    with pytest.raises(InputError, match="whole multiple"):
        MujocoPlant(dt=0.0123)


def test_lagged_rotors_start_at_hover_thrust():
    x, u = hover()
    plant = MujocoPlant(dt=0.01, mismatch=Mismatch(actuator_lag=0.05))
    plant.reset(x)
    for _ in range(50):
        plant.step(u)
    assert np.max(np.abs(plant.state() - x)) < 1e-9


def test_gusts_reach_the_plant():
    x, u = hover()
    mm = Mismatch(air_density=AIR_DENSITY, gust=3.0, gust_period=1.0, seed=1)
    plant = MujocoPlant(dt=0.01, mismatch=mm)
    plant.reset(x)
    winds = []
    for _ in range(100):
        plant.step(u)
        winds.append(plant.model.opt.wind[0])
    assert np.ptp(winds) > 1.0
    assert np.max(np.abs(plant.state()[:2])) > 1e-3  # the drone is blown around


def test_noise_is_seeded_and_only_in_the_measurement():
    x, u = hover()
    U = np.tile(u, (20, 1))
    ref = dict(x0=x, x_opt=np.tile(x, (21, 1)), u_opt=U)
    a = run_closed_loop(ModelPlant(dt=0.01), _Hold(U), noise_std=0.01, seed=3, **ref)
    b = run_closed_loop(ModelPlant(dt=0.01), _Hold(U), noise_std=0.01, seed=3, **ref)
    c = run_closed_loop(ModelPlant(dt=0.01), _Hold(U), noise_std=0.01, seed=4, **ref)
    np.testing.assert_array_equal(a.x_meas, b.x_meas)
    assert not np.array_equal(a.x_meas, c.x_meas)
    np.testing.assert_array_equal(a.x, np.tile(x, (21, 1)))  # open loop: unaffected


def test_non_finite_controller_output_stops_the_run():
    x, u = hover()
    U = np.tile(u, (20, 1))
    U[7] = np.nan
    cl = run_closed_loop(
        ModelPlant(dt=0.01), _Hold(U), x0=x, x_opt=np.tile(x, (21, 1)), u_opt=np.tile(u, (20, 1))
    )
    assert cl.status == "diverged" and "step 7" in cl.message
    assert len(cl.u) == 7 and np.all(np.isfinite(cl.u)) and np.all(np.isfinite(cl.x))


class _WatchGC(_Hold):
    """_Hold that records, per call, whether the cyclic garbage collector is on, and
    raises at step ``fail_at``."""

    def __init__(self, U, fail_at=None):
        super().__init__(U)
        self.enabled, self.fail_at = [], fail_at

    def __call__(self, t, x):
        self.enabled.append(gc.isenabled())
        if t == self.fail_at:
            raise RuntimeError("controller failed")
        return self.U[t]


def test_the_loop_runs_without_collector_pauses_and_restores_it():
    x, u = hover()
    U = np.tile(u, (20, 1))
    ref = dict(x0=x, x_opt=np.tile(x, (21, 1)), u_opt=U)
    assert gc.isenabled()
    watch = _WatchGC(U)
    run_closed_loop(ModelPlant(dt=0.01), watch, **ref)
    assert watch.enabled == [False] * 20 and gc.isenabled()
    watch = _WatchGC(U, fail_at=5)  # restored when the loop raises, too
    with pytest.raises(RuntimeError, match="controller failed"):
        run_closed_loop(ModelPlant(dt=0.01), watch, **ref)
    assert gc.isenabled()
    gc.disable()  # a caller that paused it keeps it paused
    try:
        run_closed_loop(ModelPlant(dt=0.01), _WatchGC(U), **ref)
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_perturbation_parsing():
    assert parse_perturbation("alpha=0.3, theta=0.25") == {"alpha": 0.3, "theta": 0.25}
    assert parse_perturbation("") == {}
    with pytest.raises(InputError, match="unknown state 'beta'"):
        parse_perturbation("beta=1")
    with pytest.raises(InputError, match="NAME=VALUE"):
        parse_perturbation("alpha")
    with pytest.raises(InputError, match="must be a number"):
        parse_perturbation("alpha=big")
    x0 = Scenario().initial_state(np.zeros(8))
    np.testing.assert_array_equal(x0, [0, 0, 0.3, 0.25, 0, 0, 0, 0])


def test_metrics_on_a_known_error():
    x, u = hover()
    t = np.arange(101) * 0.01
    X = np.tile(x, (101, 1))
    X[:, 1] = 0.01 * np.exp(-t)  # an altitude error decaying from 1 cm
    cl = type(
        "CL",
        (),
        {
            "t": t,
            "x": X,
            "u": np.tile(u, (100, 1)),
            "u_opt": np.tile(u, (100, 1)),
            "controller_stats": {},
            "error": X - x,
        },
    )
    m = tracking_metrics(cl, settle_tol=0.002)
    assert m["max_error"] == pytest.approx(0.01)
    assert m["final_error"] == pytest.approx(0.01 * np.exp(-1))
    assert m["settling_time_s"] is None  # 3.7 mm at the end: never below 2 mm
    m = tracking_metrics(cl, settle_tol=0.005)
    assert m["settling_time_s"] == pytest.approx(np.ceil(np.log(0.01 / 0.005) * 100) / 100)
    assert m["control_effort"] == 0.0


def test_a_run_far_from_the_trajectory_is_declared_diverged():
    x, u = hover()
    U = np.tile(u * [0.0, 1.0], (300, 1))  # no thrust: free fall
    cl = run_closed_loop(
        ModelPlant(dt=0.01),
        _Hold(U),
        x0=x,
        x_opt=np.tile(x, (301, 1)),
        u_opt=np.tile(u, (300, 1)),
        divergence={"any": 1.0},
    )
    assert cl.status == "diverged" and "exceeds 1" in cl.message
    # stopped when the fall speed g t passed 1 m/s
    assert cl.t[-1] == pytest.approx(1.0 / 9.81, abs=0.011)
    assert abs(cl.x[-1, 5]) > 1.0 and np.all(np.abs(cl.x[:-1, 5]) <= 1.0)


# -- the fused LQR loop (run_closed_loop(fast=True)) against the general loop ----------------


@pytest.fixture(scope="module")
def lqr_design():
    """A TV-LQR about a moving trajectory of the design model (3 s, a pitch manoeuvre)."""
    from quadmj.tracking import TrackingConfig, TrackingWeights, design_tracking

    x0, u0 = hover()
    t = np.arange(300) * 0.01
    U = np.column_stack([np.full(300, u0[0]), 2e-4 * np.sin(2 * np.pi * t / 1.5)])
    X = model.rollout(x0, U, dt=0.01)
    cfg = TrackingConfig()
    weights = TrackingWeights(Q=cfg.Q, R=cfg.R, QT=cfg.Q, Qi=cfg.Qi)
    return X, U, design_tracking(X, U, weights=weights, dt=0.01)


def _both_loops(design, X, U, *, mismatch=None, rotor_max=0.66708, anti_windup=True, **kw):
    from quadmj.sim import _fusable
    from quadmj.tracking import LQRController

    out = []
    for fast in (False, True):
        ctrl = LQRController(design, rotor_max=rotor_max, anti_windup=anti_windup)
        plant = MujocoPlant(dt=0.01, mismatch=mismatch)
        assert _fusable(plant, ctrl)  # so fast=True does take the fused loop
        ticks = []
        cl = run_closed_loop(
            plant,
            ctrl,
            x_opt=X,
            u_opt=U,
            fast=fast,
            progress=lambda k, n, ticks=ticks: ticks.append((k, n)),
            **kw,
        )
        out.append((cl, ctrl, ticks))
    return out


@pytest.mark.parametrize(
    "case",
    [
        dict(x0_off={"alpha": 0.3, "theta": 0.25}),  # saturates the rotors at the start
        dict(x0_off={"theta": 0.1}, noise_std=0.002, seed=5),
        dict(x0_off={"xp": 0.1}, mismatch=Mismatch(load_mass=1.4, actuator_lag=0.02)),
        dict(x0_off={"alpha": 0.3}, anti_windup=False, rotor_max=None),
        dict(x0_off={"theta": 1.45}),  # diverges: the pitch bound
        dict(x0_off={"vx": 2.0}, divergence={"any": 1.9}),  # diverges: the bound on any state
    ],
)
def test_fused_lqr_loop_is_the_general_loop_bit_for_bit(lqr_design, case):
    X, U, design = lqr_design
    case = dict(case)
    off = case.pop("x0_off")
    x0 = Scenario(perturb=off).initial_state(X[0])
    (a, ca, ta), (b, cb, tb) = _both_loops(design, X, U, x0=x0, **case)
    for name in ("t", "x", "x_meas", "u", "u_cmd", "x_opt", "u_opt"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.status, a.message, a.rotor_max, a.weight) == (
        b.status,
        b.message,
        b.rotor_max,
        b.weight,
    )
    assert ta == tb
    np.testing.assert_array_equal(ca.z, cb.z)
    if off.get("theta", 0) > 1 or "divergence" in case:
        assert a.status == "diverged"
    else:
        assert a.status == "ok" and len(a.u) == len(U)


def test_fused_loop_stops_on_a_non_finite_gain_as_the_general_loop(lqr_design):
    import dataclasses

    X, U, design = lqr_design
    K = design.K.copy()
    K[40, 0, 3] = np.nan
    bad = dataclasses.replace(design, K=K)
    (a, _, _), (b, _, _) = _both_loops(bad, X, U, x0=X[0] + 0.01)
    assert a.status == b.status == "diverged" and a.message == b.message
    assert "step 40" in b.message and len(b.u) == 40
    np.testing.assert_array_equal(a.x_meas, b.x_meas)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)


def test_a_reused_plant_runs_as_a_new_one(lqr_design):
    """Plants built in turn, each from the last one's model and data (MujocoPlant(reuse=))
    against plants built new: every Mismatch field, the same closed loop bit for bit."""
    from quadmj.params import Params
    from quadmj.tracking import LQRController

    X, U, design = lqr_design
    air = {"air_density": AIR_DENSITY}
    mismatches = [
        Mismatch(load_mass=1.3),
        Mismatch(drone_mass=0.8, drone_inertia=1.5),
        Mismatch(rotor_max=0.8, load_mass=0.9),
        Mismatch(actuator_lag=0.02),
        Mismatch(actuator_lag=0.01, load_mass=1.2),
        Mismatch(wind=1.0, **air),
        Mismatch(gust=1.5, gust_period=2.0, seed=3, **air),
        Mismatch(gust=1.0, seed=5, air_density=1.0, wind=-0.5),
        Mismatch(wind=0.7, air_density=1.1),  # after a run that wrote gusts into opt.wind
        Mismatch(link_length=1.1),
        Mismatch(link_length=1.1, load_mass=1.3),
        Mismatch(link_length=1.1, rotor_arm=0.9, load_mass=1.1),
        Mismatch(),
    ]
    params = Params(m=0.045)
    last, reused = None, 0
    for mm in mismatches:
        runs = []
        for reuse in (None, last):
            plant = MujocoPlant(dt=0.01, mismatch=mm, params=params, reuse=reuse)
            reused += reuse is not None and reuse.model is None  # it was spent on this one
            ctrl = LQRController(design, rotor_max=plant.rotor_max)
            runs.append((plant.rotor_max, plant.weight, run_closed_loop(
                plant, ctrl, x0=X[0] + 0.02, x_opt=X, u_opt=U)))  # fmt: skip
        last = plant
        (ra, wa, a), (rb, wb, b) = runs
        assert (ra, wa, a.status) == (rb, wb, b.status), mm
        for name in ("x", "x_meas", "u", "u_cmd"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=str(mm))
    assert reused == 7  # each plant after one of the same structure (others build anew)
