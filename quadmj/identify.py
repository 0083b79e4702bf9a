"""Which physical parameter makes a MuJoCo model differ from the analytic one?

Given accelerations a [S, 4] measured in MuJoCo (``qacc`` mapped to [dvx, dvy, dw_alpha,
dw_theta]) at states X [S, 8] and inputs U [S, 2], each parameter p of Table 1 is fitted
alone, by least squares of the analytic f(X, U; p)[:, 4:] to a (the others held at their
expected values); the parameters whose single fit explains the accelerations are the
likely culprits. The rotor arm l and the inertia J enter the planar model only as l / J
(the pitch acceleration l Fd / J), so a change of either is explained by both: both are
named.

The measure is the one of ``check_model`` (a): error = max over samples of
max|a - f| / max(max|f|, 1 m/s^2).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from quadmj import model as qm
from quadmj.params import Params

__all__ = ["FIT_PARAMETERS", "ParameterFit", "fit_parameters"]

#: The parameters fitted, with what they are (units).
FIT_PARAMETERS = {
    "M": ("drone mass", "kg"),
    "m": ("load mass", "kg"),
    "J": ("drone inertia", "kg m^2"),
    "L": ("link length", "m"),
    "l": ("rotor arm", "m"),
    "g": ("gravity", "m/s^2"),
}


def _error(a: np.ndarray, f: np.ndarray) -> float:
    scale = np.maximum(np.max(np.abs(f), axis=1), 1.0)
    return float(np.max(np.max(np.abs(a - f), axis=1) / scale))


@dataclasses.dataclass(frozen=True)
class ParameterFit:
    """Single-parameter fits, best first. ``error``: the error at the expected
    parameters; ``fits``: per parameter ``name``, ``value``, ``expected``, ``ratio``,
    ``error`` after its fit; ``likely``: the names whose fit explains the accelerations
    (error <= ``explained_tol``). When none does, ``pairs``: the pairs of parameters whose
    joint fit explains them (``names``, ``values``, ``expected``, ``ratios``, ``error``)."""

    error: float
    fits: tuple[dict, ...]
    likely: tuple[str, ...]
    explained_tol: float
    pairs: tuple[dict, ...] = ()

    def to_dict(self) -> dict:
        return {
            "error": self.error,
            "fits": [dict(f) for f in self.fits],
            "likely": list(self.likely),
            "pairs": [dict(p) for p in self.pairs],
            "explained_tol": self.explained_tol,
            "message": self.describe(),
        }

    def describe(self) -> str:
        """One line, e.g. 'the model behaves as if load mass m = 0.052 kg (1.3x the expected
        0.04), which explains the accelerations (error 2.2e-01 -> 1.4e-09)'."""
        if not self.likely and self.pairs:
            options = []
            for pair in self.pairs:
                options.append(" and ".join(
                    f"{FIT_PARAMETERS[n][0]} {n} = {v:.6g} {FIT_PARAMETERS[n][1]} ({r:.4g}x)"
                    for n, v, r in zip(pair["names"], pair["values"], pair["ratios"])
                ))  # fmt: skip
            return (
                f"the model behaves as if {' or '.join(options)}, which explains the "
                f"accelerations (error {self.error:.1e} -> {self.pairs[0]['error']:.1e})"
            )
        if not self.likely:
            best = self.fits[0]
            return (
                f"no parameter or pair explains the accelerations (best single: {best['name']} = "
                f"{best['value']:.6g}, error {self.error:.1e} -> {best['error']:.1e}); "
                "more than two parameters, or physics outside the model, differ"
            )
        parts = []
        for fit in self.fits:
            if fit["name"] in self.likely:
                what, unit = FIT_PARAMETERS[fit["name"]]
                parts.append(
                    f"{what} {fit['name']} = {fit['value']:.6g} {unit} ({fit['ratio']:.4g}x "
                    f"the expected {fit['expected']:.6g})"
                )
        return (
            f"the model behaves as if {' or '.join(parts)}, which explains the accelerations "
            f"(error {self.error:.1e} -> {self.fits[0]['error']:.1e})"
        )


def fit_parameters(
    X,
    U,
    a,
    *,
    params: Params | None = None,
    names: tuple[str, ...] = tuple(FIT_PARAMETERS),
    explained_tol: float = 1e-6,
) -> ParameterFit:
    """Fit each of ``names`` alone to the accelerations ``a`` [S, 4] at X [S, 8], U [S, 2]
    (see the module docstring); values within a factor 20 of the expected ones."""
    from scipy.optimize import least_squares, minimize_scalar

    params = params or Params()
    X, U, a = (np.asarray(v, dtype=float) for v in (X, U, a))
    base = qm.dynamics(X, U, params=params)[:, 4:]
    scale = np.maximum(np.max(np.abs(a), axis=1), 1.0)[:, None]

    def accel(which: tuple[str, ...], s) -> np.ndarray:
        p = params.replace(**{n: getattr(params, n) * float(np.exp(v)) for n, v in zip(which, s)})
        return qm.dynamics(X, U, params=p)[:, 4:]

    def residual(s, which):
        return ((accel(which, s) - a) / scale).ravel()

    def describe_fit(which, s) -> dict:
        expected = [getattr(params, n) for n in which]
        values = [e * float(np.exp(v)) for e, v in zip(expected, s)]
        return {
            "names": list(which),
            "values": values,
            "expected": expected,
            "ratios": [v / e for v, e in zip(values, expected)],
            "error": _error(a, accel(which, s)),
        }

    fits, start = [], {}
    for name in names:
        coarse = minimize_scalar(
            lambda v, name=name: float(np.sum(residual([v], (name,)) ** 2)),
            bounds=(-3.0, 3.0),
            method="bounded",
            options={"xatol": 1e-6},
        )
        fine = least_squares(
            residual, [coarse.x], args=((name,),), xtol=1e-15, ftol=1e-15, gtol=1e-15
        )
        start[name] = float(np.clip(fine.x[0], -3.0, 3.0))
        fit = describe_fit((name,), [start[name]])
        fits.append({"name": name, "value": fit["values"][0], "expected": fit["expected"][0],
                     "ratio": fit["ratios"][0], "error": fit["error"]})  # fmt: skip
    fits.sort(key=lambda f: f["error"])
    likely = tuple(f["name"] for f in fits if f["error"] <= explained_tol)
    pairs = []
    if not likely:  # two parameters at once (J with l is one degree of freedom: skipped)
        for which in itertools.combinations(names, 2):
            if set(which) == {"J", "l"}:
                continue
            fine = least_squares(
                residual,
                [start[n] for n in which],
                args=(which,),
                bounds=(-3.0, 3.0),
                xtol=1e-15,
                ftol=1e-15,
                gtol=1e-15,
            )
            pairs.append(describe_fit(which, fine.x))
        pairs.sort(key=lambda f: f["error"])
    return ParameterFit(
        error=_error(a, base),
        fits=tuple(fits),
        likely=likely,
        explained_tol=explained_tol,
        pairs=tuple(p for p in pairs if p["error"] <= explained_tol),
    )
