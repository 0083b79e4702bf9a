"""Input checks shared by the modules, and the state and input names: numpy only, so they
import without numba, MuJoCo or matplotlib.

Every check raises ``InputError`` (a ValueError) naming what was wrong, what was expected
and what was got.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadmj.errors import InputError

__all__ = [
    "INPUT_NAMES",
    "INPUT_UNITS",
    "NU",
    "NX",
    "STATE_NAMES",
    "STATE_UNITS",
    "check_dt",
    "diagonal_weights",
    "float_array",
    "float_tuple",
    "is_int",
    "is_real",
    "nonnegative_fields",
    "number_mapping",
    "weight_matrix",
]

NX = 8
NU = 2
STATE_NAMES = ("xp", "yp", "alpha", "theta", "vx", "vy", "w_alpha", "w_theta")
STATE_UNITS = ("m", "m", "rad", "rad", "m/s", "m/s", "rad/s", "rad/s")
INPUT_NAMES = ("Fs", "Fd")
INPUT_UNITS = ("N", "N")


def is_int(v: Any) -> bool:
    """An integer (Python or numpy), not a bool."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def is_real(v: Any) -> bool:
    """A finite real number (int or float, Python or numpy), not a bool."""
    return (is_int(v) or isinstance(v, (float, np.floating))) and math.isfinite(v)


def nonnegative_fields(obj: Any, what: str) -> None:
    """Check that every field of the frozen dataclass ``obj`` is a finite number >= 0 (a
    noise standard deviation, say) and store it as a float; ``what`` names it in errors."""
    import dataclasses

    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
            raise InputError(f"{what} {field.name} must be a number, got {value!r}")
        if not math.isfinite(value) or value < 0:
            raise InputError(f"{what} {field.name} must be a finite std >= 0, got {value!r}")
        object.__setattr__(obj, field.name, float(value))


def number_mapping(spec: Any, what: str, valid: tuple[str, ...]) -> dict[str, float]:
    """{key: float} from a mapping whose keys must be in ``valid`` (``what`` names it)."""
    values = {}
    for key, value in spec.items():
        if key not in valid:
            raise InputError(f"unknown {what} {key!r}; valid: {', '.join(valid)}")
        try:
            values[key] = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{what} {key} must be a number, got {value!r}") from None
    return values


def check_dt(dt: Any) -> float:
    """``dt`` as a positive finite float [s]."""
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise InputError(f"dt must be a positive number of seconds, got {dt!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"dt must be a positive number of seconds, got {dt!r}")
    return value


def float_tuple(value: Any, name: str, size: int, *, minimum: float | None = None) -> tuple:
    """``value`` (a sequence, an array or a scalar for size 1) as ``size`` finite floats,
    each >= ``minimum`` when given."""
    try:
        out = tuple(float(v) for v in np.ravel(value))
    except (TypeError, ValueError):
        out = ()
    bound = "" if minimum is None else f" >= {minimum:g}"
    if len(out) != size or not all(map(math.isfinite, out)):
        raise InputError(f"{name} must be {size} finite numbers{bound}, got {value!r}")
    if minimum is not None and min(out) < minimum:
        raise InputError(f"{name} must be {size} finite numbers{bound}, got {value!r}")
    return out


def diagonal_weights(value: Any, name: str, size: int, *, positive: bool) -> tuple:
    """Diagonal weights [size]: finite and >= 0, or > 0 with ``positive`` (an input weight
    R must be, or the LQ problem has no unique minimizer)."""
    out = float_tuple(value, name, size, minimum=0.0)
    if positive and min(out) <= 0:
        raise InputError(f"{name} must be > 0 ({size} numbers), got {value!r}")
    return out


def weight_matrix(W: Any, n: int, name: str, *, definite: bool) -> np.ndarray:
    """A symmetric weight [n, n] from a diagonal [n] or a full matrix [n, n].

    ``definite``: require positive definite (else positive semi-definite).
    """
    W = np.asarray(W, dtype=np.float64)
    if W.shape == (n,):
        W = np.diag(W)
    if W.shape != (n, n):
        raise InputError(f"{name} must be a diagonal [{n}] or a matrix [{n}, {n}], got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InputError(f"{name} must be finite")
    if not np.allclose(W, W.T, rtol=1e-12, atol=1e-12 * max(np.max(np.abs(W)), 1.0)):
        raise InputError(f"{name} must be symmetric")
    W = 0.5 * (W + W.T)
    lo = float(np.min(np.linalg.eigvalsh(W)))
    scale = max(float(np.max(np.abs(W))), 1e-300)
    if definite and lo <= 1e-14 * scale:
        raise InputError(f"{name} must be positive definite, its smallest eigenvalue is {lo:g}")
    if not definite and lo < -1e-12 * scale:
        raise InputError(
            f"{name} must be positive semi-definite, its smallest eigenvalue is {lo:g}"
        )
    return np.ascontiguousarray(W)


def float_array(value: Any, name: str, trailing: tuple[int, ...], meaning: str) -> np.ndarray:
    """``value`` as a C-contiguous float64 array whose trailing shape is ``trailing``, all
    finite; ``meaning`` says what it holds (for the message)."""
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a numeric array ({meaning}): {exc}") from None
    k = len(trailing)
    if arr.ndim < k or arr.shape[arr.ndim - k :] != trailing:
        want = "[..., " + ", ".join(map(str, trailing)) + "]"
        raise InputError(f"{name} must have shape {want} ({meaning}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InputError(f"{name} must be finite, got {arr[tuple(bad)]} at index {tuple(bad)}")
    return arr
