"""The prepared designs on every Dask worker, present and future (a ``WorkerPlugin``).

Scattered data lives only on the workers that hold it: when they all die (a killed
machine, a run that crashes its workers in turn), it is lost and every later task fails.
A worker plugin is kept by the scheduler and set up on every worker that joins, restarted
ones included: each worker receives the designs once, and always has them.
"""

from __future__ import annotations

from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["SHARED", "SharedDesigns"]

#: On a worker: campaign token -> the prepared designs (controller -> ``Prepared``).
SHARED: dict[str, Any] = {}


class SharedDesigns(WorkerPlugin):
    """Puts ``shared`` into ``SHARED[token]`` on each worker (removed on teardown)."""

    idempotent = False

    def __init__(self, token: str, shared: Any) -> None:
        self.token = token
        self.shared = shared

    def setup(self, worker) -> None:
        SHARED[self.token] = self.shared

    def teardown(self, worker) -> None:
        SHARED.pop(self.token, None)
