"""Model variants do what they claim in the compiled model and in the physics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.twin import TwinMap, load_model
from quadmj.variants import AIR_DENSITY, Mismatch, make_variant


@pytest.fixture(scope="module")
def nominal():
    m = load_model()
    return m, TwinMap(m)


def test_nominal_variant_is_the_shipped_model(nominal):
    m, _ = nominal
    v = make_variant()
    np.testing.assert_array_equal(v.body_mass, m.body_mass)
    np.testing.assert_array_equal(v.body_ipos, m.body_ipos)
    assert Mismatch().is_nominal and Mismatch().describe() == "nominal"


def test_scales_appear_in_the_compiled_model(nominal):
    m, tm = nominal
    v = make_variant(
        Mismatch(load_mass=1.3, link_length=1.2, drone_mass=0.9, drone_inertia=1.5, rotor_arm=0.8)
    )
    assert v.body_mass[tm.load_body] == pytest.approx(1.3 * 0.04)
    assert v.body_mass[tm.drone_body] == pytest.approx(0.9 * 0.028)
    assert v.body_inertia[tm.drone_body][1] == pytest.approx(1.5 * 0.001)
    np.testing.assert_allclose(v.body_ipos[tm.load_body], [0, 0, -0.24])
    sites = v.actuator_trnid[tm.ctrl_ids, 0]
    np.testing.assert_allclose(v.site_pos[sites, 0], [-0.04, 0.04])
    load_geom = v.geom("load").id
    np.testing.assert_allclose(v.geom_pos[load_geom], [0, 0, -0.24])
    assert v.cam_fovy[v.camera("track").id] == pytest.approx(1.2 * m.cam_fovy[m.camera("track").id])


def test_heavier_load_makes_hover_sink(nominal):
    v = make_variant(Mismatch(load_mass=1.3))
    d = mujoco.MjData(v)
    tm = TwinMap(v)
    x, u = hover()
    tm.set_state(d, x)
    tm.set_input(d, u)
    mujoco.mj_forward(v, d)
    expected = u[0] / (0.028 + 0.052) - 9.81
    assert tm.accelerations(d)[1] == pytest.approx(expected, rel=1e-9)


def test_wind_pushes_downwind_and_drag_opposes_motion():
    v = make_variant(Mismatch(air_density=AIR_DENSITY, wind=3.0))
    tm = TwinMap(v)
    d = mujoco.MjData(v)
    x, u = hover()
    tm.set_state(d, x)
    tm.set_input(d, u)
    mujoco.mj_forward(v, d)
    assert tm.accelerations(d)[0] > 0.01  # pushed along +x
    still = make_variant(Mismatch(air_density=AIR_DENSITY))
    d2 = mujoco.MjData(still)
    tm.set_state(d2, np.r_[x[:4], 2.0, 0, 0, 0])
    tm.set_input(d2, u)
    mujoco.mj_forward(still, d2)
    assert tm.accelerations(d2)[0] < -0.01  # moving +x through still air decelerates


def test_gusts_vary_and_are_seeded():
    g = Mismatch(air_density=AIR_DENSITY, wind=1.0, gust=2.0, seed=3)
    w = np.array([g.wind_at(t)[0] for t in np.linspace(0, 20, 400)])
    assert np.ptp(w) > 1.0 and np.max(np.abs(w - 1.0)) <= 2.0 + 1e-12
    assert (
        g.wind_at(1.7)[0] == Mismatch(air_density=1.2, wind=1.0, gust=2.0, seed=3).wind_at(1.7)[0]
    )
    assert g.wind_at(1.7)[0] != g.replace(seed=4).wind_at(1.7)[0]


def test_actuator_lag_filters_thrust():
    v = make_variant(Mismatch(actuator_lag=0.05))
    assert v.na == 2
    np.testing.assert_allclose(v.actuator_dynprm[:, 0], 0.05)
    d = mujoco.MjData(v)
    tm = TwinMap(v)
    tm.set_input(d, [1.0, 0.0])
    mujoco.mj_step(v, d)
    assert 0 < d.act[0] < 0.5 * 0.2  # thrust still far below the commanded 0.5 N per rotor


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"load_mass": 0.0}, "scale factor"),
        ({"wind": 2.0}, "air_density > 0"),
        ({"actuator_lag": -1.0}, ">= 0"),
        ({"link_length": float("nan")}, "finite"),
        ({"gust_period": 0.0}, "positive"),
        ({"seed": 1.5}, "integer"),
    ],
)
def test_mismatch_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        Mismatch(**kwargs)


def test_mismatch_parses_the_cli_syntax():
    mm = Mismatch.parse("load_mass=1.3; air_density=1.204, wind=2, seed=4")
    assert (mm.load_mass, mm.air_density, mm.wind, mm.seed) == (1.3, 1.204, 2.0, 4)
    assert Mismatch.parse("") == Mismatch() and Mismatch.parse(None) == Mismatch()
    with pytest.raises(InputError, match="unknown mismatch 'mass'; valid: load_mass"):
        Mismatch.parse("mass=2")
    with pytest.raises(InputError, match="mismatch must be NAME=VALUE"):
        Mismatch.parse("load_mass")
    with pytest.raises(InputError, match="load_mass must be a number"):
        Mismatch.parse("load_mass=heavy")


def test_a_lag_too_short_for_the_integrator_is_refused():
    """RK4 at 5 ms integrates a first-order lag below 5 ms / 2.785 = 1.8 ms unstably (the
    plant would diverge by itself): refused with the smallest lag it can take."""
    import pytest

    from quadmj.errors import InputError
    from quadmj.sim import MujocoPlant
    from quadmj.variants import Mismatch

    with pytest.raises(InputError, match="actuator_lag=0.0013 s is below"):
        MujocoPlant(dt=0.01, mismatch=Mismatch(actuator_lag=0.0013))
    MujocoPlant(dt=0.01, mismatch=Mismatch(actuator_lag=0.002))  # stable: accepted


# -- make_variant(reuse=True): a compiled base with its numbers set, against compiling ------


def _model_arrays(m: mujoco.MjModel) -> dict:
    """Every array of an MjModel, and its opt and stat numbers."""
    out = {}
    for name in dir(m):
        value = getattr(m, name, None) if not name.startswith("_") else None
        if isinstance(value, np.ndarray):
            out[name] = value
    for group in ("opt", "stat"):
        for name in dir(getattr(m, group)):
            value = getattr(getattr(m, group), name)
            if not name.startswith("_") and isinstance(value, (int, float, np.ndarray)):
                out[f"{group}.{name}"] = np.asarray(value)
    return out


_EVERY_FIELD = {
    "load_mass": 1.3,
    "link_length": 1.2,
    "drone_mass": 0.8,
    "drone_inertia": 1.7,
    "rotor_arm": 0.9,
    "air_density": 1.1,
    "wind": -1.5,
    "gust": 1.0,
    "gust_period": 2.0,
    "actuator_lag": 0.02,
    "rotor_max": 0.7,
    "seed": 4,
}


@pytest.mark.parametrize("field", sorted(_EVERY_FIELD))
@pytest.mark.parametrize("with_params", [False, True])
def test_a_reused_variant_is_the_compiled_variant(field, with_params):
    """Each Mismatch field (with the numbers of all the others set too), built from a
    base compiled for other numbers: every array of the model equal to compiling it,
    and the same free flight under the same inputs."""
    from quadmj.params import Params
    from quadmj.variants import _BASES

    assert set(_EVERY_FIELD) == {f for f in Mismatch.__dataclass_fields__}
    air = {"air_density": AIR_DENSITY} if field in ("wind", "gust", "gust_period", "seed") else {}
    mm = Mismatch(**{field: _EVERY_FIELD[field], **air})
    numbers = dict(load_mass=1.4, drone_mass=1.2, drone_inertia=0.6, rotor_max=1.1,
                   actuator_lag=0.01, air_density=1.0, wind=0.5)  # fmt: skip
    combined = Mismatch(**{**numbers, field: getattr(mm, field)})
    params = Params(M=0.03, m=0.05, F_max=0.8) if with_params else None
    _BASES.clear()
    for target in (mm, combined):
        other = {  # the same structure, other numbers: the base that is reused
            k: (v * 1.07 if k not in ("seed", "link_length", "rotor_arm") else v)
            for k, v in target.__dict__.items()
        }
        make_variant(Mismatch(**other), params=params)
        n_bases = len(_BASES)
        reused = make_variant(target, params=params)
        assert len(_BASES) == n_bases  # it was reused, not compiled
        compiled = make_variant(target, params=params, reuse=False)
        a, b = _model_arrays(reused), _model_arrays(compiled)
        assert a.keys() == b.keys()
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        x, u = hover()
        traj = []
        for m in (reused, compiled):
            tm, d = TwinMap(m), mujoco.MjData(m)
            tm.set_state(d, x + 0.05)
            tm.set_input(d, u * [1.1, 1] + [0, 1e-3])
            mujoco.mj_step(m, d, nstep=200)
            traj.append(np.r_[d.qpos, d.qvel, d.act])
        np.testing.assert_array_equal(traj[0], traj[1])


def test_a_reused_variant_is_a_model_of_its_own():
    m1 = make_variant(Mismatch(load_mass=1.2, air_density=1.0))
    m2 = make_variant(Mismatch(load_mass=1.3, air_density=1.0))
    m1.opt.wind[0] = 3.0  # the plant writes gusts into its model
    assert m2.opt.wind[0] == 0.0 and m1.body_mass[2] != m2.body_mass[2]
    assert make_variant(Mismatch(load_mass=1.2, air_density=1.0)).opt.wind[0] == 0.0
