"""check-model names the parameter that differs: single-parameter least-squares fits of
the analytic model to MuJoCo's accelerations, against MJCF variants with known changes."""

from __future__ import annotations

import json

import pytest

from quadmj.checkmodel import check_model
from quadmj.cli import main
from quadmj.params import Params
from quadmj.variants import Mismatch, make_variant

P = Params()


@pytest.mark.parametrize(
    "mismatch, likely, value",
    [
        (Mismatch(load_mass=1.3), {"m"}, ("m", 1.3 * P.m)),
        (Mismatch(link_length=1.2), {"L"}, ("L", 1.2 * P.L)),
        (Mismatch(drone_mass=0.8), {"M"}, ("M", 0.8 * P.M)),
        # l and J enter the planar model only as l / J: both explain a change of either
        (Mismatch(rotor_arm=1.2), {"l", "J"}, ("l", 1.2 * P.l)),
        (Mismatch(drone_inertia=1.5), {"l", "J"}, ("J", 1.5 * P.J)),
    ],
)
def test_the_changed_parameter_is_found(mismatch, likely, value):
    model = make_variant(mismatch, rotor_limits=False)
    res = check_model(model, samples=200, rollouts=False)
    assert not res.accel_passed
    fit = res.parameter_fit
    assert set(fit["likely"]) == likely
    name, expected = value
    found = next(f for f in fit["fits"] if f["name"] == name)
    assert found["value"] == pytest.approx(expected, rel=1e-6)
    assert found["error"] < 1e-6 < fit["error"]
    assert "the model behaves as if" in fit["message"]


def test_two_changes_are_found_as_a_pair_three_are_not_blamed_on_two():
    res = check_model(
        make_variant(Mismatch(load_mass=1.3, link_length=1.2), rotor_limits=False),
        samples=200,
        rollouts=False,
    )
    fit = res.parameter_fit
    assert fit["likely"] == [] and len(fit["pairs"]) == 1
    pair = fit["pairs"][0]
    assert pair["names"] == ["m", "L"] and pair["error"] < 1e-6
    assert pair["values"] == pytest.approx([1.3 * P.m, 1.2 * P.L], rel=1e-6)
    assert "load mass m = 0.052 kg (1.3x) and link length L = 0.24 m (1.2x)" in fit["message"]
    three = check_model(
        make_variant(Mismatch(load_mass=1.3, link_length=1.2, drone_mass=0.9), rotor_limits=False),
        samples=200,
        rollouts=False,
    ).parameter_fit
    assert three["likely"] == [] and three["pairs"] == []
    assert "no parameter or pair explains" in three["message"]
    assert check_model(samples=100, rollouts=False).parameter_fit is None


def test_check_model_against_changed_parameters(capsys):
    """--set params.*: the shipped twin (m = 0.04) against a design with m = 0.052."""
    argv = ["check-model", "--samples", "200", "--json"]
    assert main([*argv, "--set", "params.m=0.052"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["parameter_fit"]["likely"] == ["m"]
    assert data["parameter_fit"]["fits"][0]["value"] == pytest.approx(0.04, rel=1e-6)
    assert data["rotor_max_expected"] == pytest.approx((P.M + 0.052) * P.g)
    assert main([*argv, "--set", "params.m=0.04"]) == 0  # the twin's own value agrees
    assert json.loads(capsys.readouterr().out)["passed"]
    assert main(["check-model", "--samples", "200", "--set", "params.L=0.25"]) == 1
    assert "likely difference: the model behaves as if link length L = 0.2 m" in (
        capsys.readouterr().out
    )
