"""Every file input, bad in every way: exit code 2, one line naming the file and what was
expected, and nothing created at the output location (in-process CLI)."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from quadmj.cli import main
from quadmj.twin import default_model_path


def _bad_files(tmp: pathlib.Path, suffix: str, good: bytes) -> dict[str, pathlib.Path]:
    """missing, a directory, binary, truncated, empty; ``good`` is a valid file's bytes."""
    files = {"missing": tmp / f"missing{suffix}", "directory": tmp / f"dir{suffix}"}
    files["directory"].mkdir()
    files["binary"] = tmp / f"binary{suffix}"
    files["binary"].write_bytes(b"\x00\x01\xff\xfe" * 64)
    files["truncated"] = tmp / f"truncated{suffix}"
    files["truncated"].write_bytes(good[: len(good) // 2])
    files["empty"] = tmp / f"empty{suffix}"
    files["empty"].write_bytes(b"")
    return files


def _fails_cleanly(argv, capsys, out: pathlib.Path, *names: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for name in names:
        assert name in err, err
    assert not out.exists(), f"{out} was created for a bad input"
    return err


CONFIG_EXPECTED = {
    "missing": "no such file",
    "directory": "not a regular file",
    "binary": "binary file",
    "truncated": "not valid TOML",
}


@pytest.mark.parametrize("kind", [*CONFIG_EXPECTED, "wrong key", "wrong value", "not text"])
def test_bad_config_file(tmp_path, capsys, kind):
    files = _bad_files(tmp_path, ".toml", b'dt = 0.01\n[newton]\nrtol = 1e-12\nmethod = "exact"\n')
    files["wrong key"] = tmp_path / "wrong_key.toml"
    files["wrong key"].write_text("[newton]\nrtoll = 1e-12\n")
    files["wrong value"] = tmp_path / "wrong_value.toml"
    files["wrong value"].write_text('dt = "fast"\n')
    files["not text"] = tmp_path / "latin1.toml"
    files["not text"].write_bytes("name = 'caf\xe9'\n".encode("latin-1"))
    out = tmp_path / "out"
    path = files[kind]
    argv = ["optimize", "--task", "2", "--duration", "1", "--config", str(path), "--out", str(out)]
    expected = {
        **CONFIG_EXPECTED,
        "wrong key": "unknown setting 'rtoll'",
        "wrong value": "dt expects float",
        "not text": "not UTF-8 text",
    }[kind]
    _fails_cleanly(argv, capsys, out, str(path), expected)


MJCF_EXPECTED = {
    "missing": "no such file",
    "directory": "not a regular file",
    "binary": "binary file",
    "truncated": "could not parse MJCF",
    "empty": "could not parse MJCF",
}


@pytest.mark.parametrize("kind", [*MJCF_EXPECTED, "no joints", "not MJCF"])
def test_bad_model_file(tmp_path, capsys, kind):
    files = _bad_files(tmp_path, ".xml", default_model_path().read_bytes())
    files["no joints"] = tmp_path / "bare.xml"
    files["no joints"].write_text("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    files["not MJCF"] = tmp_path / "page.xml"
    files["not MJCF"].write_text("<html><body>hello</body></html>")
    expected = {**MJCF_EXPECTED, "no joints": "has no joint", "not MJCF": "could not parse"}[kind]
    path = files[kind]
    out = tmp_path / "out"
    video = out / "v.mp4"
    argv = ["track", "--duration", "1", "--no-ics", "--model", str(path), "--out", str(out)]
    _fails_cleanly([*argv, "--video", str(video)], capsys, out, str(path), expected)
    assert main(["check-model", "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and expected in err and "Traceback" not in err


NPZ_EXPECTED = {
    "missing": "no such file",
    "directory": "not a regular file",
    "binary": "cannot be read as an .npz archive",
    "truncated": "cannot be read as an .npz archive",
    "empty": "cannot be read as an .npz archive",
}


def _good_npz(tmp: pathlib.Path) -> bytes:
    t = np.arange(5) * 0.1
    np.savez_compressed(tmp / "good.npz", t=t, x=np.random.default_rng(0).normal(size=(5, 8)))
    return (tmp / "good.npz").read_bytes()


@pytest.mark.parametrize("kind", [*NPZ_EXPECTED, "no x", "wrong shape", "npy", "bad mismatch"])
def test_bad_npz_to_render(tmp_path, capsys, kind):
    files = _bad_files(tmp_path, ".npz", _good_npz(tmp_path))
    t = np.arange(5) * 0.1
    files["no x"] = tmp_path / "no_x.npz"
    np.savez(files["no x"], t=t)
    files["wrong shape"] = tmp_path / "shape.npz"
    np.savez(files["wrong shape"], t=t, x=np.zeros((5, 7)))
    files["npy"] = tmp_path / "array.npz"
    with open(files["npy"], "wb") as f:
        np.save(f, np.zeros(3))
    files["bad mismatch"] = tmp_path / "mismatch.npz"
    np.savez(files["bad mismatch"], t=t, x=np.zeros((5, 8)), mismatch=np.array('{"mass": 2}'))
    expected = {
        **NPZ_EXPECTED,
        "no x": "has no x array",
        "wrong shape": "x must be an array [N, 8]",
        "npy": "single .npy array",
        "bad mismatch": "mismatch record",
    }[kind]
    path = files[kind]
    out = tmp_path / "videos" / "v.mp4"
    (tmp_path / "videos").mkdir()
    _fails_cleanly(["render", str(path), "--out", str(out)], capsys, out, str(path), expected)


def test_render_captions_come_from_the_run(tmp_path, monkeypatch, capsys):
    from quadmj import render

    seen = []

    def capture(out, x, **kwargs):
        seen.append(kwargs["labels"])
        return pathlib.Path(out)

    monkeypatch.setattr(render, "render_video", capture)
    t = np.arange(5) * 0.1
    np.savez(tmp_path / "trajectory.npz", t=t, x=np.zeros((5, 8)), cost=1.5, task="2")
    run = tmp_path / "run"
    run.mkdir()
    np.savez(run / "closed_loop.npz", t=t, x=np.zeros((5, 8)), controller="mpc", plant="model")
    (run / "summary.json").write_text('{"verdict": "offset"}')
    assert main(["render", str(tmp_path / "trajectory.npz"), "--label", "plan"]) == 0
    assert main(["render", str(run / "closed_loop.npz")]) == 0
    assert seen[0] == {"run": "plan", "trajectory": "optimal (Newton), task 2", "cost": "1.5"}
    assert seen[1] == {"controller": "MPC", "plant": "Euler model", "verdict": "offset"}
    argv = ["render", str(run / "closed_loop.npz"), "--label", "a", "--label", "b"]
    assert main(argv) == 2
    assert "one --label per file" in capsys.readouterr().err
