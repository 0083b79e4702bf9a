"""Where a run's files go, so that runs do not overwrite each other.

A run's *name* (``track_name``, ``optimize_name``) carries what makes it different from
the default run of its command: the controller and plant, a plant mismatch, a non-default
perturbation, disturbances, noise, a user MJCF, switched-off features, the verdict's
tolerance and changed task settings, e.g.
``track-task2-mpc-mujoco-actuator_lag0.02``. Its *identity* (``run_identity``) is a short
hash of every setting that shapes its results; ``summary.json`` records it, and ``claim``
refuses a folder that holds a run of another identity (the same command run twice may
overwrite its own files).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from quadmj.errors import InputError

__all__ = [
    "IDENTITY_KEY",
    "claim",
    "optimize_name",
    "render_video_path",
    "run_identity",
    "settings_suffix",
    "track_name",
    "track_video_path",
]

#: summary.json's key for the run's identity.
IDENTITY_KEY = "run_id"

_MAX_SUFFIX = 32


def _num(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return ",".join(_num(v) for v in value)
    return str(value)


def _slug(text: str) -> str:
    """Letters, digits, '.', '_' and '-' only (safe in any file system and shell)."""
    text = re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-")
    return re.sub(r"-{2,}", "-", text)


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _hash(data: Any, n: int = 10) -> str:
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def settings_suffix(task) -> str:
    """The task's settings that differ from its registered defaults, as a name part
    (``'dt0.005'``, ``'newton.method-exact'``); a hash when they do not fit in a short name;
    '' for the registered task."""
    from quadmj.tasks import get_task

    base = _flatten(get_task(task.name).to_dict())
    mine = _flatten(task.to_dict())
    changed = [k for k in mine if mine[k] != base.get(k) and k != "TT"]
    if not changed:
        return ""
    parts = []
    for key in changed:
        short = key.removeprefix("newton.")
        value = _num(mine[key])
        parts.append(f"{short}{value}" if value[:1].isdigit() else f"{short}-{value}")
    text = _slug("-".join(parts))
    if len(text) > _MAX_SUFFIX:
        text = "set-" + _hash({k: mine[k] for k in changed}, 8)
    return text


def optimize_name(task) -> str:
    """``optimize-task<T>[-<changed settings>]``."""
    suffix = settings_suffix(task)
    return f"optimize-task{task.name}" + (f"-{suffix}" if suffix else "")


def _scenario_parts(settings) -> list[str]:
    from quadmj.runs import DEFAULT_ICS, TrackSettings
    from quadmj.sim import Scenario

    st, default, sc = settings, TrackSettings(), settings.scenario
    parts = []
    if not sc.mismatch.is_nominal:
        parts.append(sc.mismatch.describe().replace("=", "").replace(", ", "-"))
    if dict(sc.perturb) != dict(Scenario().perturb):
        parts.append(
            "from-" + "-".join(f"{k}{v:g}" for k, v in sc.perturb.items())
            if sc.perturb
            else "unperturbed"
        )
    for d in sc.disturbances:
        parts.append(f"{d.kind}-{d.body}-fx{d.fx:g}-fy{d.fy:g}-t{d.t:g}")
    if np.any(np.asarray(sc.noise_std, dtype=float) > 0):
        parts.append(f"noise{_num(sc.noise_std)}" + (f"-seed{sc.seed}" if sc.seed else ""))
    if getattr(sc, "sensors", None) is not None:
        parts.append(f"{sc.sensors}-{sc.estimator}")
    for name in ("sensor_noise", "process_noise"):
        value = getattr(sc, name, None)
        if value is not None and value != getattr(Scenario(), name, None):
            parts.append(f"{name.replace('_', '-')}-" + _hash(dataclasses.asdict(value), 6))
    if st.model_path is not None:
        parts.append(pathlib.Path(st.model_path).stem)
    if not st.rotor_limits:
        parts.append("unlimited")
    if not st.integral:
        parts.append("plain")
    if st.terminal != default.terminal:
        parts.append(f"terminal-{st.terminal}")
    if not st.anti_windup and st.controller == "lqr":
        parts.append("no-anti-windup")
    if st.controller == "mpc":
        if st.mpc.horizon != default.mpc.horizon:
            parts.append(f"h{st.mpc.horizon}")
        if st.mpc.weights != default.mpc.weights:
            parts.append(f"{st.mpc.weights}-weights")
        for name, text in (("qp", "{}"), ("bounds", "{}-bounds"), ("budget_ms", "budget{:g}ms")):
            value = getattr(st.mpc, name, None)
            if value is not None and value != getattr(default.mpc, name, None):
                parts.append(text.format(value))
        if getattr(st.mpc, "relinearize", False):
            parts.append("rti")
    if st.Qi is not None:
        parts.append(f"Qi{_num(tuple(st.Qi))}")
    if st.duration is not None:
        parts.append(f"{st.duration:g}s")
    if (st.tol, st.tol_window) != (default.tol, default.tol_window):
        parts.append(f"tol{st.tol:g}-over{st.tol_window:g}s")
    if tuple(st.ics) != tuple(TrackSettings(ics=DEFAULT_ICS).ics):
        parts.append("ics-" + _hash([dict(ic) for ic in st.ics], 6) if st.ics else "no-ics")
    return parts


def track_name(task, settings, *, video: bool = False) -> str:
    """``track-task<T>-<controller>-<plant>[-<what differs>]``; ``video=True`` gives the
    video's file stem, ``task<T>_<controller>_<plant>[_<what differs>]``."""
    rest = _scenario_parts(settings)
    suffix = settings_suffix(task)
    if suffix:
        rest.append(suffix)
    tail = _slug("-".join(rest))
    if len(tail) > 2 * _MAX_SUFFIX:
        tail = _hash(rest, 8)
    if video:
        head = f"task{task.name}_{settings.controller}_{settings.plant}"
        return head + (f"_{tail}" if tail else "")
    head = f"track-task{task.name}-{settings.controller}-{settings.plant}"
    return head + (f"-{tail}" if tail else "")


def track_video_path(task, settings, *, out: str | None, name: str | None) -> pathlib.Path:
    """The video's default path: beside the run's files when ``out`` is given
    (``OUT/<name>.mp4``), else ``videos/<name>.mp4``."""
    stem = name or track_name(task, settings, video=True)
    if out is not None:
        return pathlib.Path(out) / f"{stem}.mp4"
    return pathlib.Path("videos") / f"{stem}.mp4"


def run_identity(kind: str, task, settings=None) -> str:
    """A short hash of everything that shapes a run's results: the command, the task's
    settings and the tracking settings."""
    data: dict[str, Any] = {"kind": kind, "task": task.to_dict()}
    if settings is not None:
        data["settings"] = dataclasses.asdict(settings)
    return _hash(data, 16)


def claim(
    out_dir: str | os.PathLike,
    identity: str,
    *,
    files: tuple = (),
    force: bool = False,
    hint: str = "choose another --out or --name",
    legacy: Mapping[str, Any] | None = None,
) -> pathlib.Path:
    """Check that ``out_dir`` may receive the run ``identity``: it does not exist, is
    empty, or holds this same run (its summary.json records ``identity``); and that each
    path of ``files`` outside it (e.g. the video) does not exist or was written by this
    same run. Else an ``InputError`` saying how to keep both runs (or ``force=True`` to
    replace them). ``legacy``: summary.json entries that identify the same run in a folder
    written before run identities existed. Creates nothing."""
    out = pathlib.Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out must be a folder, but {out} is a file")
    recorded, own, summary = _recorded(out)
    if recorded is None and legacy and summary is not None and _matches(summary, legacy):
        recorded = identity  # the same run, written by an earlier quadmj
    if not force and out.is_dir() and any(out.iterdir()) and recorded != identity:
        what = "a different run" if recorded else "files of another run (or an older quadmj)"
        raise InputError(f"{out} holds {what}; {hint}, or pass --force to replace it")
    for path in files:
        p = pathlib.Path(path)
        if force or not p.exists() or (recorded == identity and _same(p, own)):
            continue
        raise InputError(f"{p} exists and belongs to another run; {hint}, or pass --force")
    return out


def _recorded(out: pathlib.Path) -> tuple[str | None, set[str], dict | None]:
    """The identity, the file paths and the whole of ``out/summary.json``."""
    try:
        data = json.loads((out / "summary.json").read_text())
        return data.get(IDENTITY_KEY), set(map(str, data.get("files", {}).values())), data
    except (OSError, ValueError, AttributeError):
        return None, set(), None


def _matches(summary: dict, entries: Mapping[str, Any]) -> bool:
    from quadmj.io import to_jsonable

    wanted = json.loads(json.dumps(to_jsonable(dict(entries))))
    return all(summary.get(k) == v for k, v in wanted.items())


def _same(path: pathlib.Path, paths: set[str]) -> bool:
    target = os.path.realpath(path)
    return any(os.path.realpath(p) == target for p in paths)


def render_video_path(files, *, out: str | None = None, video: str | None = None) -> pathlib.Path:
    """Where ``quadmj render`` writes: ``video`` as given; else one file gives
    ``<its folder>/<its stem>.mp4`` and several ``videos/<folder1>_vs_<folder2>....mp4``,
    both moved into ``out`` when it is given."""
    if video is not None:
        if out is not None:
            raise InputError("give either --out DIR or --video FILE.mp4, not both")
        return pathlib.Path(video)
    if out is not None and pathlib.Path(out).suffix.lower() == ".mp4":
        raise InputError(f"--out is a folder; for a video file use --video {out}")
    paths = [pathlib.Path(f) for f in files]
    if len(paths) == 1:
        default = paths[0].with_suffix(".mp4")
    else:
        names = [_slug(p.parent.name or p.stem) or p.stem for p in paths]
        default = pathlib.Path("videos") / ("_vs_".join(names) + ".mp4")
    return pathlib.Path(out) / default.name if out is not None else default
