"""quadmj: a planar quadrotor with a suspended load, from the report's model to MuJoCo.

The public API lives in one module per concept (``quadmj.model``, ``quadmj.twin``,
``quadmj.newton``, ...); the names below are re-exported lazily so that ``import quadmj``
(and ``quadmj --help``) does not pay for numba, MuJoCo or OSQP until they are used.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "Params": "quadmj.params",
    "InputError": "quadmj.errors",
    "dynamics": "quadmj.model",
    "step": "quadmj.model",
    "jacobians": "quadmj.model",
    "rollout": "quadmj.model",
    "hover": "quadmj.equilibria",
    "find_equilibrium": "quadmj.equilibria",
    "TwinMap": "quadmj.twin",
    "load_model": "quadmj.twin",
    "Mismatch": "quadmj.variants",
    "make_variant": "quadmj.variants",
    "check_model": "quadmj.checkmodel",
    "show": "quadmj.notebook",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'quadmj' has no attribute {name!r}")


def __dir__():
    return __all__
