"""Output files, written atomically: a crash or Ctrl-C never leaves a half-written file
under the final name (the data goes to a temporary file in the same folder, which is
renamed over the target only once complete)."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import tempfile
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from quadmj.errors import InputError

__all__ = [
    "atomic_path",
    "ensure_dir",
    "parse_pairs",
    "save_json",
    "save_npz",
    "to_jsonable",
]


def parse_pairs(text: str, what: str) -> dict[str, str]:
    """``"a=1, b=2"`` -> {"a": "1", "b": "2"} (commas or semicolons between pairs); an
    InputError naming ``what`` when a pair has no '='."""
    pairs = {}
    for part in text.replace(";", ",").split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        if not sep or not key.strip():
            raise InputError(f"{what} must be NAME=VALUE[,NAME=VALUE...], got {text!r}")
        pairs[key.strip()] = value.strip()
    return pairs


def ensure_dir(path: str | os.PathLike) -> pathlib.Path:
    """Create the output folder ``path`` (and parents); InputError if that is impossible."""
    path = pathlib.Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output folder {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK):
        raise InputError(f"output folder {path} is not writable")
    return path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[pathlib.Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on any
    exception (KeyboardInterrupt included) it is deleted and the exception re-raised."""
    path = pathlib.Path(path)
    ensure_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".partial{suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = pathlib.Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_npz(path: str | os.PathLike, arrays: Mapping[str, Any]) -> pathlib.Path:
    """``np.savez_compressed`` to ``path``, atomically."""
    path = pathlib.Path(path)
    with atomic_path(path, ".npz") as tmp:
        np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
    return path


def to_jsonable(value: Any) -> Any:
    """numpy scalars/arrays, tuples, enums and paths made JSON-friendly."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, pathlib.PurePath):
        return str(value)
    if hasattr(value, "value") and hasattr(value, "name"):  # enum
        return value.value
    return value


def save_json(path: str | os.PathLike, data: Any) -> pathlib.Path:
    """Pretty JSON to ``path``, atomically."""
    path = pathlib.Path(path)
    with atomic_path(path, ".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(data), indent=2) + "\n")
    return path
