"""Shared fixtures. MUJOCO_GL is chosen before anything imports mujoco."""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)


def random_states(rng: np.random.Generator, n: int):
    """n random states and inputs spanning the flight envelope (angles beyond +-pi/2)."""
    lo = np.array([-2, -2, -np.pi, -np.pi / 2, -3, -3, -8, -8])
    x = rng.uniform(lo, -lo, size=(n, 8))
    u = np.column_stack([rng.uniform(0.0, 3.0, n), rng.uniform(-0.5, 0.5, n)])
    return x, u
