"""Robustness campaigns: many scenarios x controllers, run locally or on a Dask cluster.

  spec        CampaignSpec, axes (NAME=LO:HI ranges by Latin hypercube, NAME=a,b,c grids)
  evaluate    one run: prepared design + scenario -> a database row
  executors   ProcessPool (default), DaskLocal, DaskScheduler
  store       DIR/campaign.sqlite: the runs table, resume, spec check
  report      runs.csv, summary.json (Wilson ci95), plots
  sweep       sweep(spec, out_dir) and show(out_dir, run_id=...)

Names are re-exported lazily (Dask, matplotlib and MuJoCo load only when used).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CampaignSpec": "quadmj.campaign.spec",
    "RunOptions": "quadmj.campaign.spec",
    "parse_axis": "quadmj.campaign.spec",
    "load_spec_file": "quadmj.campaign.spec",
    "register_axis": "quadmj.campaign.spec",
    "ProcessPool": "quadmj.campaign.executors",
    "DaskLocal": "quadmj.campaign.executors",
    "DaskScheduler": "quadmj.campaign.executors",
    "make_executor": "quadmj.campaign.executors",
    "sweep": "quadmj.campaign.sweep",
    "show": "quadmj.campaign.sweep",
    "SweepResult": "quadmj.campaign.sweep",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'quadmj.campaign' has no attribute {name!r}")


def __dir__():
    return __all__
