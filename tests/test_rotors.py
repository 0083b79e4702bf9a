"""Rotor limits: the mapping, the two saturations, MuJoCo's clamp, the variants."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.params import Params
from quadmj.rotors import clip_rotors, from_rotors, limit_margin, saturate, to_rotors
from quadmj.sim import ModelPlant, MujocoPlant
from quadmj.twin import TwinMap, load_model
from quadmj.variants import Mismatch, make_variant

F_MAX = Params().rotor_max


def test_rotor_limit_defaults_to_thrust_to_weight_two():
    p = Params()
    assert p.rotor_max == pytest.approx((p.M + p.m) * p.g)
    assert Params(m=0.05).rotor_max == pytest.approx((0.028 + 0.05) * 9.81)
    assert Params(F_max=0.5).rotor_max == 0.5
    for bad in (0.0, -1.0, float("nan"), "1"):
        with pytest.raises(InputError, match="F_max"):
            Params(F_max=bad)


def test_mapping_round_trip(rng):
    u = rng.normal(size=(50, 2))
    f = to_rotors(u)
    np.testing.assert_allclose(f[:, 0] + f[:, 1], u[:, 0])
    np.testing.assert_allclose(f[:, 1] - f[:, 0], u[:, 1])
    np.testing.assert_allclose(from_rotors(f), u, atol=1e-15)


def test_saturations_are_feasible_and_keep_feasible_inputs(rng):
    u = rng.uniform(-3, 3, size=(2000, 2))
    for sat in (saturate, clip_rotors):
        f = to_rotors(sat(u, F_MAX))
        assert np.all(f >= -1e-15) and np.all(f <= F_MAX + 1e-15)
    inside = from_rotors(rng.uniform(0, F_MAX, size=(100, 2)))
    np.testing.assert_array_equal(saturate(inside, F_MAX), inside)
    np.testing.assert_array_equal(clip_rotors(inside, F_MAX), inside)
    np.testing.assert_array_equal(saturate(u, None), u)


def test_torque_first_keeps_the_torque_that_clipping_drops():
    """A full collective thrust with a torque: clipping both rotors at F_max drops the
    torque entirely; the torque-first saturation keeps it and lowers Fs instead."""
    u = np.array([3 * F_MAX, 0.4])
    clipped, sat = clip_rotors(u, F_MAX), saturate(u, F_MAX)
    assert clipped[1] == pytest.approx(0.0)
    assert sat[1] == pytest.approx(0.4) and sat[0] == pytest.approx(2 * F_MAX - 0.4)
    # a torque beyond what one rotor can give is clipped to +-F_max, at Fs = F_max
    np.testing.assert_allclose(saturate([F_MAX, -5.0], F_MAX), [F_MAX, -F_MAX])


def test_mujoco_clamps_thrust_at_ctrlrange_and_clip_rotors_predicts_it(rng):
    m = load_model()
    d = mujoco.MjData(m)
    tm = TwinMap(m)
    np.testing.assert_allclose(tm.thrust_range, [[0, F_MAX], [0, F_MAX]], rtol=1e-5)
    for u in rng.uniform([-1, -2], [3, 2], size=(20, 2)):
        tm.set_input(d, u)
        mujoco.mj_forward(m, d)
        force = d.actuator_force[tm.ctrl_ids]  # thrust of (Fl, Fr) MuJoCo applies
        np.testing.assert_allclose(force, to_rotors(clip_rotors(u, tm.rotor_max)), atol=1e-12)
        np.testing.assert_allclose(tm.applied_input(u), clip_rotors(u, tm.rotor_max), atol=1e-12)


def test_plants_apply_the_limits_and_report_them():
    x, _ = hover()
    for plant in (MujocoPlant(dt=0.01), ModelPlant(dt=0.01)):
        plant.reset(x)
        applied = plant.step([5.0, 0.0])
        np.testing.assert_allclose(applied, [2 * F_MAX, 0.0], rtol=1e-5)
        assert plant.rotor_max == pytest.approx(F_MAX, rel=1e-5)
    for plant in (
        MujocoPlant(dt=0.01, rotor_limits=False),
        ModelPlant(dt=0.01, rotor_limits=False),
    ):
        plant.reset(x)
        np.testing.assert_allclose(plant.step([5.0, -1.0]), [5.0, -1.0])
        assert plant.rotor_max is None


def test_variants_scale_the_limit_and_follow_the_design_parameters():
    assert TwinMap(make_variant(Mismatch(rotor_max=0.5))).rotor_max == pytest.approx(0.5 * F_MAX)
    p = Params(m=0.05, F_max=0.9)
    plant = MujocoPlant(dt=0.01, params=p, mismatch=Mismatch(load_mass=1.2))
    got = plant.physical_params()
    assert got["m"] == pytest.approx(0.06) and got["rotor_max"] == pytest.approx(0.9)
    assert got["M"] == pytest.approx(p.M) and got["L"] == pytest.approx(p.L)
    assert plant.weight == pytest.approx((p.M + 0.06) * p.g)


def test_lagged_rotors_start_at_this_plants_hover_thrust():
    """A heavier drone with lagged rotors starts with the thrust that holds it (the
    default parameters' hover thrust would drop it at once)."""
    plant = MujocoPlant(dt=0.01, mismatch=Mismatch(drone_mass=1.25, actuator_lag=0.03))
    plant.reset(hover()[0])
    thrust = plant.data.act[plant.model.actuator_actadr[plant.map.ctrl_ids]] * plant.map.gain
    assert np.sum(thrust) == pytest.approx(plant.weight)
    assert plant.weight == pytest.approx((1.25 * 0.028 + 0.04) * 9.81)


def test_limit_margin_of_trajectories():
    ok = limit_margin(np.tile([0.667, 0.0], (10, 1)), F_MAX)
    assert ok["within"] and ok["margin"] == pytest.approx(0.5, abs=1e-3)
    bad = limit_margin(np.array([[0.667, 0.0], [0.2, 0.5]]), F_MAX)
    assert not bad["within"] and bad["margin"] < 0 and "violate" in bad["message"]


def test_anti_windup_cuts_the_overshoot_after_a_long_saturation():
    """Climbing 0.8 m with rotors limited to 0.6 of the hover thrust each (thrust-to-weight
    1.2) saturates them for most of a second; while they are saturated the position error
    stays large. Integrating it anyway (no anti-windup) stores an error that the
    integrator unwinds as an overshoot; conditional integration does not."""
    from quadmj.sim import run_closed_loop
    from quadmj.tracking import LQRController, TrackingWeights, design_tracking

    x, u = hover(0.0, 0.0)
    X, U = np.tile(x, (801, 1)), np.tile(u, (800, 1))
    w = TrackingWeights(Q=(20, 45, 5, 5, 4, 5, 20, 4), R=(1, 2), QT=(15, 30, 2, 2, 4, 4, 8, 2))
    design = design_tracking(X, U, weights=w, dt=0.01)
    f_max = 0.6 * Params().hover_thrust
    x0 = x.copy()
    x0[1] = -0.8
    out = {}
    for aw in (True, False):
        plant = ModelPlant(dt=0.01, params=Params(F_max=f_max))
        ctrl = LQRController(design, rotor_max=f_max, anti_windup=aw)
        cl = run_closed_loop(plant, ctrl, x0=x0, x_opt=X, u_opt=U)
        assert cl.status == "ok"
        saturated = np.any(to_rotors(cl.u) >= f_max - 1e-9, axis=1)
        out[aw] = (saturated.sum() * 0.01, cl.x[:, 1].max())
    (sat_aw, over_aw), (sat_no, over_no) = out[True], out[False]
    assert sat_aw >= 0.7 and sat_no >= 0.9  # seconds at the limit
    assert over_aw < 0.07 and over_no > 0.4 and over_no > 6 * over_aw


def test_apply_writes_ctrl_like_set_input_and_returns_the_clamp(rng):
    m = load_model()
    d1, d2 = mujoco.MjData(m), mujoco.MjData(m)
    tm = TwinMap(m)
    for u in rng.uniform([-1, -2], [3, 2], size=(20, 2)):
        tm.set_input(d1, u)
        applied = tm.apply(d2, u)
        np.testing.assert_allclose(d2.ctrl, d1.ctrl, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(applied, tm.applied_input(u), atol=1e-15)
