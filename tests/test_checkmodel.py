"""``check_model`` passes the shipped twin and fails deliberately wrong ones."""

from __future__ import annotations

import json

import pytest

from quadmj.checkmodel import check_model
from quadmj.cli import main
from quadmj.twin import default_model_path


def _variant_file(tmp_path, old: str, new: str):
    text = default_model_path().read_text()
    assert old in text
    path = tmp_path / "variant.xml"
    path.write_text(text.replace(old, new))
    return path


@pytest.fixture(scope="module")
def nominal_check():
    return check_model(samples=300)


def test_shipped_twin_passes(nominal_check):
    r = nominal_check
    assert r.passed
    assert r.accel_max_rel_error <= 1e-6
    assert r.lin_order == pytest.approx(2.0, abs=0.15)
    # (c): explicit Euler is first order against the continuous solution, mj RK4 fourth
    errs = [row["explicit_euler"] for row in r.rollout_table]
    assert errs[-2] / errs[-1] == pytest.approx(2.0, rel=0.25)
    rk4 = [row["mujoco_RK4"] for row in r.rollout_table]
    assert rk4[-2] / rk4[-1] > 10


@pytest.mark.parametrize(
    "old, new",
    [
        ('mass="0.04"', 'mass="0.05"'),  # wrong load mass
        ('<site name="rotor_right" pos="0.05 0 0"', '<site name="rotor_right" pos="0.06 0 0"'),
        ('diaginertia="0.001 0.001 0.001"', 'diaginertia="0.0012 0.0012 0.0012"'),  # wrong J
    ],
)
def test_wrong_twin_fails(tmp_path, old, new):
    r = check_model(_variant_file(tmp_path, old, new), samples=200)
    assert not r.passed
    assert r.accel_max_rel_error > 1e-3


def test_sphere_inertia_is_detected(tmp_path):
    """A load with a sphere geom's own inertia (not a point mass) is a visible error."""
    path = _variant_file(
        tmp_path,
        '<inertial pos="0 0 -0.2" mass="0.04" diaginertia="1e-12 1e-12 1e-12"/>',
        '<inertial pos="0 0 -0.2" mass="0.04" diaginertia="4e-6 4e-6 4e-6"/>',
    )
    assert not check_model(path, samples=200).accel_passed


def test_cli_check_model_exit_codes(tmp_path, capsys):
    assert main(["check-model", "--samples", "100", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is True and out["accel_samples"] == 100
    wrong = _variant_file(tmp_path, 'mass="0.04"', 'mass="0.05"')
    assert main(["check-model", "--samples", "100", "--model", str(wrong)]) == 1
    assert "NO" in capsys.readouterr().out
    assert main(["check-model", "--model", str(tmp_path / "nope.xml")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody>")
    assert main(["check-model", "--model", str(bad)]) == 2
    nojoint = _variant_file(tmp_path, 'name="alpha"', 'name="beta"')
    nojoint.write_text(nojoint.read_text().replace('joint="alpha"', 'joint="beta"'))  # encoder
    assert main(["check-model", "--model", str(nojoint)]) == 2
    assert "no joint named 'alpha'" in capsys.readouterr().err
    assert main(["check-model", "--samples", "-3"]) == 2
