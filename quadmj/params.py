"""Physical parameters of the quadrotor with a suspended load (report, Table 1).

All quantities in SI units. ``Params`` is frozen and validated on construction, so a
value that reaches the model is always finite and physically meaningful.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quadmj.errors import InputError

__all__ = ["Params"]


@dataclasses.dataclass(frozen=True)
class Params:
    """Table 1 of the report.

    Attributes:
      M: drone mass [kg].
      m: load mass [kg] (a point mass at the end of the link).
      J: drone moment of inertia about the axis normal to the plane [kg m^2].
      g: gravitational acceleration [m/s^2].
      L: length of the massless link from the drone's centre of mass to the load [m].
      l: rotor arm, distance of each rotor from the drone's centre of mass [m].
      F_max: the largest thrust of one rotor [N]; None (default) means (M + m) g, a
        thrust-to-weight ratio of 2 for the two rotors together. Each rotor pushes with
        a thrust in [0, F_max] (it cannot pull).
    """

    M: float = 0.028
    m: float = 0.04
    J: float = 0.001
    g: float = 9.81
    L: float = 0.2
    l: float = 0.05
    F_max: float | None = None

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "F_max" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise InputError(
                    f"Params.{field.name} must be a real number, got {type(value).__name__}"
                )
            if not math.isfinite(value):
                raise InputError(f"Params.{field.name} must be finite, got {value!r}")
            if value <= 0:
                raise InputError(
                    f"Params.{field.name} must be positive (a mass, inertia, length, "
                    f"gravity or thrust), got {value!r}"
                )
            object.__setattr__(self, field.name, float(value))

    @property
    def hover_thrust(self) -> float:
        """Total thrust that holds the system still, (M + m) g [N]."""
        return (self.M + self.m) * self.g  # the same expression as in model.f_into

    @property
    def rotor_max(self) -> float:
        """The largest thrust of one rotor [N]: F_max, or (M + m) g when it is None."""
        return self.hover_thrust if self.F_max is None else self.F_max

    def replace(self, **changes: float) -> Params:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_array(self) -> np.ndarray:
        """``[M, m, J, g, L, l]`` as float64, the layout the compiled kernels read."""
        return np.array([self.M, self.m, self.J, self.g, self.L, self.l], dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)
