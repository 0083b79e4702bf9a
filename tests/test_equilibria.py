"""Equilibria: the closed-form hover and the general root finder."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj import model
from quadmj.equilibria import find_equilibrium, hover
from quadmj.errors import InputError
from quadmj.params import Params


def test_hover_closed_form():
    x, u = hover(2.0, 1.0)
    np.testing.assert_array_equal(x, [2, 1, 0, 0, 0, 0, 0, 0])
    assert u[0] == pytest.approx((0.028 + 0.04) * 9.81) and u[1] == 0
    np.testing.assert_array_equal(model.dynamics(x, u), np.zeros(8))


def test_finder_finds_hover_from_a_nearby_guess():
    eq = find_equilibrium({"xp": 2.0, "yp": 1.0}, guess={"alpha": 0.3, "theta": -0.2, "Fs": 0.5})
    assert eq.success, eq.message
    x_h, u_h = hover(2.0, 1.0)
    np.testing.assert_allclose(eq.x, x_h, atol=1e-9)
    np.testing.assert_allclose(eq.u, u_h, atol=1e-9)


def test_finder_finds_the_inverted_load():
    eq = find_equilibrium(guess={"alpha": 2.8})
    assert eq.success, eq.message
    assert eq.x[2] == pytest.approx(np.pi, abs=1e-9)
    assert eq.x[3] == pytest.approx(0.0, abs=1e-9)
    assert eq.u[0] == pytest.approx(Params().hover_thrust, rel=1e-9)
    assert np.max(np.abs(model.dynamics(eq.x, eq.u))) <= 1e-10


def test_inverted_load_is_unstable_and_hover_is_not_exponentially_unstable():
    inv = find_equilibrium(guess={"alpha": 3.0})
    Ac, _ = model.continuous_jacobians(inv.x, inv.u)
    assert np.max(np.linalg.eigvals(Ac).real) > 1.0  # a real unstable pole
    x_h, u_h = hover()
    Ac_h, _ = model.continuous_jacobians(x_h, u_h)
    assert np.max(np.linalg.eigvals(Ac_h).real) <= 1e-9  # pendulum: marginal, not unstable


@pytest.mark.parametrize(
    "fixed",
    [{"xp": 0, "yp": 0, "theta": 0.3}, {"xp": 0, "yp": 0, "Fs": 1.0}, {"vx": 1.0}],
)
def test_finder_reports_when_no_equilibrium_exists(fixed):
    eq = find_equilibrium(fixed)
    assert not eq.success
    assert "no equilibrium" in eq.message and eq.residual > 1e-3


def test_finder_rejects_unknown_names():
    with pytest.raises(InputError, match="unknown coordinate.*'beta'.*valid names"):
        find_equilibrium({"beta": 1.0})
    with pytest.raises(InputError, match="must be finite"):
        find_equilibrium({"alpha": float("nan")})
