"""Reference curves: the quintic's boundary conditions, derivatives, symmetry; the task
references' construction and velocity modes."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.equilibria import hover
from quadmj.errors import InputError
from quadmj.reference import build_reference, poly5_coefficients, ref_curve


def test_quintic_meets_all_boundary_conditions(rng):
    for _ in range(20):
        t0, T = rng.uniform(-2, 2), rng.uniform(0.1, 5)
        y0, v0, a0, yf, vf, af = rng.normal(size=6)
        k = poly5_coefficients(T, y0, v0, a0, yf, vf, af)
        poly = np.polynomial.Polynomial(k)
        np.testing.assert_allclose(
            [
                poly(0),
                poly.deriv(1)(0),
                poly.deriv(2)(0),
                poly(T),
                poly.deriv(1)(T),
                poly.deriv(2)(T),
            ],
            [y0, v0, a0, yf, vf, af],
            rtol=1e-9,
            atol=1e-9,
        )
        # and ref_curve evaluates that polynomial
        t = np.linspace(t0, t0 + T, 7)
        y, dy, ddy = ref_curve(t, t0, y0, t0 + T, yf, v0=v0, a0=a0, vf=vf, af=af)
        np.testing.assert_allclose(y[1:-1], poly(t[1:-1] - t0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dy, poly.deriv(1)(t - t0), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ddy, poly.deriv(2)(t - t0), rtol=1e-9, atol=1e-9)


def test_rest_to_rest_quintic_is_the_smoothstep_and_symmetric():
    r = np.linspace(0, 1, 101)
    y, _, _ = ref_curve(r, 0.0, 2.0, 1.0, 5.0)
    np.testing.assert_allclose(y, 2 + 3 * (10 * r**3 - 15 * r**4 + 6 * r**5), atol=1e-13)
    np.testing.assert_allclose(y + y[::-1], 2.0 + 5.0, atol=1e-13)  # point symmetric


def test_derivatives_match_finite_differences(rng):
    t = np.linspace(0.3, 2.7, 50)
    y0, yf, v0, vf = rng.normal(size=4)
    f = lambda s: ref_curve(s, 0.0, y0, 3.0, yf, v0=v0, vf=vf)  # noqa: E731
    y, dy, ddy = f(t)
    h = 1e-5
    np.testing.assert_allclose(dy, (f(t + h)[0] - f(t - h)[0]) / (2 * h), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(ddy, (f(t + h)[1] - f(t - h)[1]) / (2 * h), rtol=1e-6, atol=1e-7)


def test_curve_holds_outside_its_interval_and_vectorizes():
    y, dy, ddy = ref_curve([-1.0, 5.0], 0.0, [0.0, 1.0], 2.0, [2.0, -1.0])
    np.testing.assert_array_equal(y, [[0.0, 1.0], [2.0, -1.0]])
    np.testing.assert_array_equal(dy, 0.0)
    np.testing.assert_array_equal(ddy, 0.0)
    with pytest.raises(InputError, match="tf > t0"):
        ref_curve([0.0], 1.0, 0.0, 1.0, 1.0)


@pytest.fixture
def eqs():
    x0, u0 = hover(0, 0)
    x1, u1 = hover(2, 1)
    return x0, u0, x1, u1


def test_smooth_reference_is_thirds_with_report_sampling(eqs):
    ref = build_reference("smooth", *eqs, TT=3000, dt=0.01)
    assert ref.x.shape == (3000, 8) and ref.u.shape == (2999, 2)
    np.testing.assert_array_equal(ref.x[:1001, :2], 0.0)  # first third, and r = 0 at 1000
    np.testing.assert_array_equal(ref.x[2000:, :2], [[2.0, 1.0]] * 1000)
    r = 999 / 1000  # the last poly5 sample
    s = 10 * r**3 - 15 * r**4 + 6 * r**5
    np.testing.assert_allclose(ref.x[1999, :2], [2 * s, s], rtol=1e-14)
    np.testing.assert_array_equal(ref.x[:, 2:], 0.0)  # angles and velocities stay zero
    np.testing.assert_allclose(ref.u, [[(0.028 + 0.04) * 9.81, 0.0]] * 2999)
    np.testing.assert_allclose(ref.t, np.arange(3000) * 0.01)


def test_step_and_double_s(eqs):
    step = build_reference("step", *eqs, TT=1000, dt=0.01)
    np.testing.assert_array_equal(step.x[:500, :2], 0.0)
    np.testing.assert_array_equal(step.x[500:, :2], [[2.0, 1.0]] * 500)
    ds = build_reference("doubles", *eqs, TT=3000, dt=0.01)
    np.testing.assert_array_equal(ds.x[2000, :2], [2.0, 1.0])  # the fall starts at eq1
    assert 0 < ds.x[-1, 0] < 1e-7  # ... and stops one sample short of eq0
    # rise and fall mirror each other: rise(k) + fall(k) = eq0 + eq1
    np.testing.assert_allclose(
        ds.x[1000:2000, :2] + ds.x[2000:3000, :2], [[2.0, 1.0]] * 1000, atol=1e-14
    )


def test_consistent_velocities_are_the_position_derivatives(eqs):
    ref = build_reference("smooth", *eqs, TT=3000, dt=0.01, velocity="consistent")
    fd = np.gradient(ref.x[:, :2], 0.01, axis=0)
    np.testing.assert_allclose(ref.x[1:-1, 4:6], fd[1:-1], atol=2e-5)
    assert ref.x[1500, 4] == pytest.approx(2 * 1.875 / 10.0)  # peak speed 15/8 dy / T
    report = build_reference("smooth", *eqs, TT=3000, dt=0.01)
    np.testing.assert_array_equal(report.x[:, :4], ref.x[:, :4])


def test_any_states_and_inputs_are_interpolated(rng):
    a, b = rng.normal(size=8), rng.normal(size=8)
    ua, ub = rng.normal(size=2), rng.normal(size=2)
    ref = build_reference("smooth", a, ua, b, ub, TT=300, dt=0.1)
    np.testing.assert_allclose(ref.x[0], a)
    np.testing.assert_allclose(ref.x[-1], b)
    np.testing.assert_allclose(ref.u[-1], ub)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"kind": "zigzag"}, "unknown reference 'zigzag'; valid: step, smooth, doubles"),
        ({"velocity": "fast"}, "unknown velocity mode"),
        ({"TT": 3}, "TT must be"),
        ({"dt": 0.0}, "dt must be"),
        ({"x_eq0": np.zeros(7)}, "x_eq0 must have shape"),
    ],
)
def test_reference_bad_input(eqs, kwargs, match):
    x0, u0, x1, u1 = eqs
    args = {
        "kind": "smooth",
        "x_eq0": x0,
        "u_eq0": u0,
        "x_eq1": x1,
        "u_eq1": u1,
        "TT": 300,
        "dt": 0.01,
        **kwargs,
    }
    kind = args.pop("kind")
    with pytest.raises(InputError, match=match):
        build_reference(
            kind, args.pop("x_eq0"), args.pop("u_eq0"), args.pop("x_eq1"), args.pop("u_eq1"), **args
        )
