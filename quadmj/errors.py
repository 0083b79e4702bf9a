"""Errors quadmj raises for bad input: the CLI turns them into exit code 2."""

from __future__ import annotations

__all__ = ["InputError", "RenderUnavailable"]


class InputError(ValueError):
    """Input that quadmj cannot use; the message says what was wrong and what was expected."""


class RenderUnavailable(RuntimeError):
    """No OpenGL context (or no working video encoder) here, so no video can be made;
    re-exported as ``quadmj.render.RenderUnavailable``."""
