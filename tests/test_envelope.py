"""Issue #8's envelope: with rotor limits on and the default settings, both controllers
end 'tracked' on task 2 (MuJoCo, the report's perturbed start) at the corners of every
single plant change, and from the corners of the initial offsets on the nominal plant.
The full 30 s horizon is kept: the verdict judges its last 5 s."""

from __future__ import annotations

import pytest

from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.sim import Scenario
from quadmj.tasks import get_task
from quadmj.variants import AIR_DENSITY, Mismatch

PLANT_CORNERS = [
    ("load_mass", 0.5), ("load_mass", 1.6), ("link_length", 0.7), ("link_length", 1.3),
    ("drone_mass", 0.8), ("drone_mass", 1.25), ("drone_inertia", 0.5), ("drone_inertia", 2.0),
    ("rotor_arm", 0.8), ("rotor_arm", 1.2), ("actuator_lag", 0.03),
]  # fmt: skip
OFFSETS = [{"alpha": 1.0}, {"alpha": -1.0}, {"theta": 0.4}, {"theta": -0.4},
           {"vx": 1.5}, {"vx": -1.5}, {"vy": 1.5}, {"vy": -1.5}]  # fmt: skip
CASES = (
    [(f"{k}={v:g}", Scenario(mismatch=Mismatch(**{k: v}))) for k, v in PLANT_CORNERS]
    + [("wind=3", Scenario(mismatch=Mismatch(air_density=AIR_DENSITY, wind=3.0)))]
    + [("noise=0.003", Scenario(noise_std=0.003, seed=1))]
    + [(",".join(f"{k}0={v:g}" for k, v in o.items()), Scenario(perturb=o)) for o in OFFSETS]
)


@pytest.fixture(scope="module", params=["lqr", "mpc"])
def prepared(request):
    return prepare(get_task("2"), TrackSettings(controller=request.param, ics=()))


@pytest.mark.integration
@pytest.mark.parametrize("label, scenario", CASES, ids=[c[0] for c in CASES])
def test_both_controllers_track_across_the_envelope(prepared, label, scenario):
    v = simulate(prepared, scenario).verdict
    assert v.verdict == "tracked", (label, v.reasons)


@pytest.mark.integration
def test_gusts_stay_bounded_and_the_verdict_says_what_it_judged(prepared):
    scenario = Scenario(mismatch=Mismatch(air_density=AIR_DENSITY, gust=3.0, seed=1))
    r = simulate(prepared, scenario)
    cl = r.closed_loop
    import numpy as np

    pos = np.hypot(cl.error[:, 0], cl.error[:, 1])
    rms10 = float(np.sqrt(np.mean(pos[cl.t >= cl.t[-1] - 10.0] ** 2)))
    assert cl.status == "ok" and rms10 <= 0.03
    assert r.verdict.verdict in ("tracked", "offset") and r.verdict.reasons
    assert f"over the last {r.verdict.window:g} s" in r.verdict.reasons[0]
