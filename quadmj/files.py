"""Reading the files a user hands to quadmj, validated at the boundary.

Every reader raises ``InputError`` with one line that names the file and says what was
expected, for a file that is missing, not a regular file, unreadable, binary where text is
expected, truncated, of the wrong kind or with the wrong contents; none of them writes
anything. The CLI turns that into exit code 2.

  read_text(path, what)           text of a UTF-8 file
  load_toml(path, what)           a TOML document as a dict
  load_npz(path, what, required)  every array of an .npz archive (loaded now, not lazily)
  load_mjcf(path)                 an MJCF compiled to an MjModel that has the twin's joints
"""

from __future__ import annotations

import os
import pathlib
import sys
import zipfile
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from quadmj.errors import InputError

__all__ = ["load_mjcf", "load_npz", "load_toml", "read_text", "regular_file"]


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def regular_file(path: str | os.PathLike, what: str) -> pathlib.Path:
    """``path`` if it is an existing regular file, else InputError naming ``what``."""
    p = pathlib.Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file (expected {what})")
    if not p.is_file():
        raise InputError(f"{p}: is a directory or not a regular file (expected {what})")
    if not os.access(p, os.R_OK):
        raise InputError(f"{p}: not readable (expected {what})")
    return p


def read_text(path: str | os.PathLike, what: str) -> str:
    """The UTF-8 text of ``path``; a binary file (NUL bytes, invalid UTF-8) is an error."""
    p = regular_file(path, what)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc}); expected {what}") from None
    if b"\0" in data:
        raise InputError(f"{p}: is a binary file, expected {what}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: is not UTF-8 text (byte {exc.start}), expected {what}") from None


def load_toml(path: str | os.PathLike, what: str = "a TOML file of settings") -> dict:
    """The TOML document at ``path`` (a dict of keys and tables)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: is not valid TOML ({_one_line(exc)}); expected {what}") from None


def load_npz(
    path: str | os.PathLike, what: str, *, required: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Every array of the .npz archive at ``path``, read now (a truncated member fails
    here, not later); ``required`` names arrays that must be present."""
    p = regular_file(path, what)
    try:
        z = np.load(p, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a plain .npy array, not an archive
            raise InputError(f"{p}: is a single .npy array, expected {what}")
        with z:
            data = {k: z[k] for k in z.files}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        reason = _one_line(exc) or type(exc).__name__
        raise InputError(
            f"{p}: cannot be read as an .npz archive ({reason}); expected {what}"
        ) from None
    missing = [k for k in required if k not in data]
    if missing:
        raise InputError(f"{p}: has no {', '.join(missing)} array; expected {what}")
    return data


def load_mjcf(path: str | os.PathLike):
    """The MJCF at ``path`` compiled (``quadmj.twin.load_model``) and checked to have the
    joints and actuators quadmj needs (``TwinMap``); the message names the file."""
    from quadmj.twin import TwinMap, load_model

    what = "an MJCF model of the drone with its load (like models/quadrotor_load.xml)"
    p = regular_file(path, what)
    read_text(p, what)  # a binary file is named as such, not as an XML error
    try:
        model = load_model(p)
        TwinMap(model)
    except InputError as exc:
        msg = _one_line(exc)
        raise InputError(msg if str(p) in msg else f"{p}: {msg}") from None
    return model
