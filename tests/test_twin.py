"""The MuJoCo twin against the analytic model, and the name-resolving map."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import random_states

from quadmj import model
from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.twin import TwinMap, default_model_path, load_model
from quadmj.variants import make_variant


def unclamped(m: mujoco.MjModel) -> mujoco.MjModel:
    """The physics without the rotor limits: random inputs may lie outside ctrlrange."""
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL
    return m


@pytest.fixture(scope="module")
def twin():
    m = unclamped(load_model())
    return m, mujoco.MjData(m), TwinMap(m)


def test_shipped_model_exists_and_has_table_1_parameters(twin):
    m, _, tm = twin
    assert default_model_path().is_file()
    assert m.body_mass[tm.drone_body] == pytest.approx(0.028)
    assert m.body_mass[tm.load_body] == pytest.approx(0.04)
    assert m.body_inertia[tm.drone_body][1] == pytest.approx(0.001)
    assert np.linalg.norm(m.body_ipos[tm.load_body]) == pytest.approx(0.2)
    assert -m.opt.gravity[2] == pytest.approx(9.81)
    sites = m.actuator_trnid[tm.ctrl_ids, 0]
    np.testing.assert_allclose(m.site_pos[sites, 0], [-0.05, 0.05])
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


def test_state_round_trip(twin, rng):
    m, d, tm = twin
    for x, u in zip(*random_states(rng, 50)):
        tm.set_state(d, x)
        tm.set_input(d, u)
        np.testing.assert_allclose(tm.state(d), x, atol=1e-14)
        np.testing.assert_allclose(tm.input(d), u, atol=1e-14)


def test_alpha_is_absolute_in_the_world(twin, rng):
    """The load sits at (xp + L sin alpha, yp - L cos alpha) for the report's alpha."""
    m, d, tm = twin
    for x, _ in zip(*random_states(rng, 20)):
        tm.set_state(d, x)
        mujoco.mj_kinematics(m, d)
        load = d.xipos[tm.load_body]
        np.testing.assert_allclose(
            [load[0], load[2]], [x[0] + 0.2 * np.sin(x[2]), x[1] - 0.2 * np.cos(x[2])], atol=1e-12
        )
        # thrust direction (-sin theta, cos theta): the drone's body z axis
        zaxis = d.xmat[tm.drone_body].reshape(3, 3)[:, 2]
        np.testing.assert_allclose([zaxis[0], zaxis[2]], [-np.sin(x[3]), np.cos(x[3])], atol=1e-12)


def test_twin_accelerations_equal_the_analytic_ones(twin, rng):
    m, d, tm = twin
    X, U = random_states(rng, 1000)
    f = model.dynamics(X, U)[:, 4:]
    worst = 0.0
    for i in range(len(X)):
        tm.set_state(d, X[i])
        tm.set_input(d, U[i])
        mujoco.mj_forward(m, d)
        a = tm.accelerations(d)
        worst = max(worst, np.max(np.abs(a - f[i])) / max(np.max(np.abs(f[i])), 1.0))
    assert worst <= 1e-6, worst


def test_hover_gives_zero_acceleration_in_mujoco(twin):
    m, d, tm = twin
    for xp, yp in [(0, 0), (2, 1)]:
        x, u = hover(xp, yp)
        tm.set_state(d, x)
        tm.set_input(d, u)
        mujoco.mj_forward(m, d)
        assert np.max(np.abs(d.qacc)) <= 1e-12


def test_transition_fd_agrees_with_analytic_jacobians_to_second_order(twin, rng):
    """One semi-implicit Euler step differs from explicit Euler by dt^2 da/dx in the position
    rows (q+ = q + dt v+ = q + dt v + dt^2 a), so the difference is O(dt^2) and equals
    dt^2 * [da/dx, da/du] in those rows: checked to the finite-difference accuracy."""
    m0, _, tm = twin
    m = make_variant(rotor_limits=False)  # transitionFD respects ctrlrange whatever the flag
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    d = mujoco.MjData(m)
    rows = np.r_[tm.dof_adr, m.nv + tm.dof_adr]
    for x, u in zip(*random_states(rng, 10)):
        errs = []
        for dt in (0.01, 0.005):
            m.opt.timestep = dt
            tm.set_state(d, x)
            tm.set_input(d, u)
            mujoco.mj_forward(m, d)
            A = np.zeros((2 * m.nv, 2 * m.nv))
            B = np.zeros((2 * m.nv, m.nu))
            mujoco.mjd_transitionFD(m, d, 1e-7, True, A, B, None, None)
            A_mj = tm.Tx @ A[np.ix_(rows, rows)] @ np.linalg.inv(tm.Tx)
            B_mj = tm.Tx @ B[np.ix_(rows, tm.ctrl_ids)] @ tm.Tu
            A_an, B_an = model.jacobians(x, u, dt=dt)
            Ac, Bc = model.continuous_jacobians(x, u)
            # the predicted semi-implicit correction
            A_pred, B_pred = A_an.copy(), B_an.copy()
            A_pred[:4] += dt**2 * Ac[4:]
            B_pred[:4] += dt**2 * Bc[4:]
            np.testing.assert_allclose(A_mj, A_pred, atol=2e-6)
            np.testing.assert_allclose(B_mj, B_pred, atol=2e-6)
            errs.append(max(np.max(np.abs(A_mj - A_an)), np.max(np.abs(B_mj - B_an))))
        assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)  # O(dt^2)


def test_map_reads_signs_and_relative_hinges_from_the_model():
    """A twin written with flipped axes and an absolute load hinge maps to the same x."""
    xml = """
    <mujoco><option><flag contact="disable"/></option><worldbody>
      <body name="carriage">
        <joint name="xp" type="slide" axis="-1 0 0"/><joint name="yp" type="slide" axis="0 0 1"/>
        <inertial pos="0 0 0" mass="0.028" diaginertia="1e-6 1e-6 1e-6"/>
        <body name="drone"><joint name="theta" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 0" mass="1e-9" diaginertia="0.001 0.001 0.001"/>
          <site name="l" pos="-0.05 0 0"/><site name="r" pos="0.05 0 0"/></body>
        <body name="load"><joint name="alpha" type="hinge" axis="0 -1 0"/>
          <inertial pos="0 0 -0.2" mass="0.04" diaginertia="1e-12 1e-12 1e-12"/></body>
      </body></worldbody>
      <actuator><motor name="Fl" site="l" gear="0 0 2 0 0 0"/>
                <motor name="Fr" site="r" gear="0 0 2 0 0 0"/></actuator></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    tm = TwinMap(m)
    assert not tm.alpha_relative
    np.testing.assert_allclose(np.diag(tm.T), [-1, 1, 1, -1])
    d = mujoco.MjData(m)
    x = np.array([0.3, -0.2, 0.4, 0.1, 0.5, -0.5, 1.0, -1.0])
    tm.set_state(d, x)
    np.testing.assert_allclose(d.qpos, [-0.3, -0.2, -0.1, 0.4])
    tm.set_input(d, [1.0, 0.2])
    np.testing.assert_allclose(d.ctrl, [0.2, 0.3])  # thrust / gear
    mujoco.mj_kinematics(m, d)
    load = d.xipos[m.body("load").id]
    np.testing.assert_allclose(load[[0, 2]], [0.3 + 0.2 * np.sin(0.4), -0.2 - 0.2 * np.cos(0.4)])


def test_missing_joint_or_actuator_is_named():
    xml = """<mujoco><worldbody><body><joint name="xp" type="slide" axis="1 0 0"/>
      <geom size=".1"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    with pytest.raises(InputError, match="no joint named 'yp'.*it has: xp"):
        TwinMap(m)


def test_wrong_joint_axis_is_refused():
    xml = (default_model_path().read_text()).replace(
        '<joint name="xp" type="slide" axis="1 0 0"/>',
        '<joint name="xp" type="slide" axis="0 1 0"/>',
    )
    m = mujoco.MjModel.from_xml_string(xml)
    with pytest.raises(InputError, match="joint 'xp' .* along world x"):
        TwinMap(m)


def test_load_model_errors(tmp_path):
    with pytest.raises(InputError, match="model file not found"):
        load_model(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body>")
    with pytest.raises(InputError, match="could not parse MJCF"):
        load_model(bad)
