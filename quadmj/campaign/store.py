"""The campaign database: ``DIR/campaign.sqlite`` (stdlib ``sqlite3``, WAL journal).

Table ``meta`` (key, value): ``spec`` (the canonical JSON of the ``CampaignSpec``),
``digest``, ``created``, ``quadmj_version``.

Table ``runs``, one row per finished run, committed as it arrives (only the process that
runs the campaign writes; workers return rows):

  run_id TEXT PRIMARY KEY    "s<scenario:06d>-<controller>"
  scenario_id, controller    the scenario (same draws for every controller)
  <one column per axis>      the varied values, named as the axes
  scenario_seed, scenario    the scenario's seed and its full JSON (perturb, mismatch, noise)
  verdict                    tracked | offset | diverged | error (a run that raised)
  reasons                    JSON list of short strings
  status, message            the closed loop's mechanics ("ok" / "diverged")
  final_error, rms_error, max_error, tail_error   position errors [m]; tail_error: the
                             largest over the verdict window (the verdict's window_error;
                             for a diverged run, over the window before it was stopped)
  settling_time_s, steps, wall_s (the whole run), sim_wall_s (the loop), real_time_factor
  cpu_s                      the run's CPU time in its worker [s] (wall_s on a loaded machine
                             also counts the other processes; a database written before
                             this column existed goes on without it)
  solve_ms_p50, solve_ms_p99, solve_ms_max, qp_failures, deadline_misses   (MPC)
  saturation_share           share of steps with a saturated rotor
  max_limit_excess, swing_max   how far beyond the rotor limits the controller asked [N],
                             the load's largest swing |alpha - alpha*| [rad]
  error                      the exception message of a run that raised (else NULL)
  worker, finished_at        who ran it (host:pid), when (UTC ISO 8601)

A second ``INSERT`` of the same run_id is ignored, so a run is never counted twice.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import pathlib
import sqlite3
from collections.abc import Iterable, Mapping
from typing import Any

from quadmj.errors import InputError

__all__ = ["DB_NAME", "FIXED_COLUMNS", "Store"]

DB_NAME = "campaign.sqlite"

#: (name, SQL type) of the columns every campaign has; axis columns come after controller.
FIXED_COLUMNS: tuple[tuple[str, str], ...] = (
    ("run_id", "TEXT PRIMARY KEY"),
    ("scenario_id", "INTEGER NOT NULL"),
    ("controller", "TEXT NOT NULL"),
)
RESULT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("scenario_seed", "INTEGER"),
    ("scenario", "TEXT"),
    ("verdict", "TEXT NOT NULL"),
    ("reasons", "TEXT"),
    ("status", "TEXT"),
    ("message", "TEXT"),
    ("final_error", "REAL"),
    ("rms_error", "REAL"),
    ("max_error", "REAL"),
    ("tail_error", "REAL"),
    ("settling_time_s", "REAL"),
    ("steps", "INTEGER"),
    ("wall_s", "REAL"),
    ("cpu_s", "REAL"),
    ("sim_wall_s", "REAL"),
    ("real_time_factor", "REAL"),
    ("solve_ms_p50", "REAL"),
    ("solve_ms_p99", "REAL"),
    ("solve_ms_max", "REAL"),
    ("qp_failures", "INTEGER"),
    ("deadline_misses", "INTEGER"),
    ("saturation_share", "REAL"),
    ("max_limit_excess", "REAL"),
    ("swing_max", "REAL"),
    ("error", "TEXT"),
    ("worker", "TEXT"),
    ("finished_at", "TEXT"),
)


def _sql_value(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    if isinstance(v, float) and math.isnan(v):
        return None
    if hasattr(v, "item"):  # numpy scalar
        return v.item()
    return v


class Store:
    """An open campaign database (see the module docstring). Use ``Store.open``."""

    def __init__(self, path: pathlib.Path, axes: Iterable[str]) -> None:
        self.path = pathlib.Path(path)
        self.axes = tuple(axes)
        self.columns = tuple(
            [c for c, _ in FIXED_COLUMNS] + list(self.axes) + [c for c, _ in RESULT_COLUMNS]
        )
        self.conn = sqlite3.connect(self.path, timeout=30.0)
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=NORMAL")
        present = {r[1] for r in self.conn.execute("PRAGMA table_info(runs)")}
        #: result columns this database lacks (written by an older quadmj): not stored
        self.absent = {c for c, _ in RESULT_COLUMNS if present and c not in present}

    @classmethod
    def open(cls, out_dir: str | os.PathLike, spec) -> Store:
        """Open ``out_dir/campaign.sqlite`` for ``spec``: create it, or check that it holds
        the same campaign (InputError naming the differences otherwise)."""
        from quadmj import __version__
        from quadmj.io import ensure_dir

        path = pathlib.Path(out_dir) / DB_NAME
        if check_resumable(out_dir, spec):
            return cls(path, [a.name for a in spec.axes])
        ensure_dir(out_dir)
        store = cls(path, [a.name for a in spec.axes])
        cols = list(FIXED_COLUMNS) + [(a.name, _axis_type(a)) for a in spec.axes]
        cols += list(RESULT_COLUMNS)
        with store.conn:
            store.conn.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
            store.conn.execute(
                "CREATE TABLE runs (" + ", ".join(f'"{n}" {t}' for n, t in cols) + ")"
            )
            store.conn.execute("CREATE INDEX runs_controller ON runs (controller, verdict)")
            now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            store.conn.executemany(
                "INSERT INTO meta VALUES (?, ?)",
                [
                    ("spec", json.dumps(spec.to_dict(), sort_keys=True)),
                    ("digest", spec.digest),
                    ("created", now),
                    ("quadmj_version", __version__),
                ],
            )
        return store

    def done_ids(self) -> set[str]:
        return {r[0] for r in self.conn.execute("SELECT run_id FROM runs")}

    def insert(self, row: Mapping[str, Any]) -> bool:
        """Insert and commit one row (missing columns are NULL); False if run_id exists."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"unknown column(s) {sorted(unknown)}")
        names = [c for c in self.columns if c in row and c not in self.absent]
        sql = (
            "INSERT INTO runs (" + ", ".join(f'"{n}"' for n in names) + ") VALUES ("
            + ", ".join("?" for _ in names) + ") ON CONFLICT(run_id) DO NOTHING"
        )  # fmt: skip
        with self.conn:
            cur = self.conn.execute(sql, [_sql_value(row[n]) for n in names])
        return cur.rowcount == 1

    def rows(self) -> list[dict[str, Any]]:
        """Every row as a dict (reasons decoded), ordered by run_id."""
        cur = self.conn.execute("SELECT * FROM runs ORDER BY run_id")
        names = [d[0] for d in cur.description]
        out = []
        for values in cur:
            row = dict(zip(names, values))
            row["reasons"] = json.loads(row["reasons"]) if row.get("reasons") else []
            out.append(row)
        return out

    def row(self, run_id: str) -> dict[str, Any] | None:
        for r in self.rows():
            if r["run_id"] == run_id:
                return r
        return None

    def close(self) -> None:
        """Fold the WAL into campaign.sqlite (one self-contained file) and close."""
        try:
            self.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        finally:
            self.conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


def _axis_type(axis) -> str:
    return "INTEGER" if axis.kind.integer else "REAL"


def read_spec(path: str | os.PathLike) -> dict[str, Any]:
    """The stored spec of a campaign database (InputError if it is not one)."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / DB_NAME
    if not path.is_file():
        raise InputError(f"no campaign database at {path}")
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            (text,) = conn.execute("SELECT value FROM meta WHERE key = 'spec'").fetchone()
        finally:
            conn.close()
    except (sqlite3.Error, TypeError) as exc:
        raise InputError(f"{path} is not a quadmj campaign database: {exc}") from None
    return json.loads(text)


def check_resumable(out_dir: str | os.PathLike, spec) -> bool:
    """True if ``out_dir`` holds this campaign (resume), False if it holds none;
    InputError naming the differences if it holds another."""
    from quadmj.campaign.spec import spec_differences

    path = pathlib.Path(out_dir) / DB_NAME
    if not path.exists():
        return False
    diff = spec_differences(read_spec(path), spec.to_dict())
    if diff:
        raise InputError(
            f"{path} holds another campaign ({'; '.join(diff)}); use another --out or "
            "delete the folder"
        )
    return True
