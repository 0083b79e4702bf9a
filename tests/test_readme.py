"""The README's commands and its Python example stay true."""

from __future__ import annotations

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _command_after(heading: str) -> str:
    match = re.search(re.escape(heading) + r".*?```sh\n(.+?)\n```", README, re.S)
    assert match, f"no shell block after {heading!r}"
    return match.group(1).strip()


def test_two_commands_make_their_own_venv():
    run = _command_after("Install and run the main job")
    test = _command_after("Install and run the tests")
    for cmd in (run, test):
        assert cmd.startswith("python3 -m venv .venv && .venv/bin/pip install")
    assert run.endswith("quadmj track --task 2")
    assert test.endswith("-m pytest -q")
    assert "Install and run the tests" in (ROOT / ".ci" / "run").read_text()


def test_python_example_runs():
    match = re.search(r"## Python\n\n```python\n(.+?)\n```", README, re.S)
    assert match
    code = match.group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    res, run = namespace["res"], namespace["run"]
    assert res.converged and abs(res.cost - 147.5404) < 1e-4
    assert run.ok and run.metrics["final_error"] < 5e-3
