"""Automatic tuning of the tracking weights (``quadmj tune``), with Optuna.

  space    the searched parameters (Q, R, Qi entries, MPC horizon and terminal scale)
  score    the robust score of a campaign and the per-run evaluation
  study    TuneSpec, tune(): the Optuna study (RDB storage, resume, pruning), validation
  report   tuned.toml and the plots

Names are re-exported lazily (Optuna and matplotlib load only when used).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Param": "quadmj.tuning.space",
    "SearchSpace": "quadmj.tuning.space",
    "default_space": "quadmj.tuning.space",
    "load_space_file": "quadmj.tuning.space",
    "parse_param": "quadmj.tuning.space",
    "Score": "quadmj.tuning.score",
    "score": "quadmj.tuning.score",
    "TuneSpec": "quadmj.tuning.study",
    "TuneResult": "quadmj.tuning.study",
    "tune": "quadmj.tuning.study",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'quadmj.tuning' has no attribute {name!r}")


def __dir__():
    return __all__
