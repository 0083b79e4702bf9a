"""The task registry: defaults, overrides, TOML, errors."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj import cli
from quadmj.errors import InputError
from quadmj.tasks import TASKS, get_task, load_overrides


def test_registry_holds_the_report_settings():
    t1, t2, ds = get_task("1"), get_task("2"), get_task("doubles")
    assert (t1.reference, t1.TT, t1.dt) == ("step", 1000, 0.01)
    assert (t2.reference, t2.TT) == ("smooth", 3000) and (ds.reference, ds.TT) == ("doubles", 3000)
    assert t1.Q == (100, 100, 100, 100, 10, 10, 10, 10) and t1.R == (0.01, 0.01)
    assert t1.QT == (10, 100, 1000, 1000, 10, 10, 10, 10)
    assert (
        t2.Q == (20, 45, 5, 5, 4, 5, 20, 4)
        and t2.R == (1, 2)
        and t2.QT == (15, 30, 2, 2, 4, 4, 8, 2)
    )
    assert t2.start == (0, 0) and t2.end == (2, 1) and t2.guess == "hover"
    assert t2.newton.armijo_c == 1e-4
    assert tuple(TASKS) == cli.TASK_NAMES


def test_overrides_from_strings_and_values():
    t = get_task(
        "2",
        {
            "dt": "0.005",
            "duration": 3,
            "Q": "1,2,3,4,5,6,7,8",
            "newton.rtol": "1e-12",
            "params.m": "0.05",
            "armijo": "report",
            "newton.store_iterates": "0,2",
        },
    )
    assert t.dt == 0.005 and t.TT == 600 and t.Q == (1, 2, 3, 4, 5, 6, 7, 8)
    assert t.newton.rtol == 1e-12 and t.params.m == 0.05 and t.newton.armijo_c == 0.5
    assert t.newton.store_iterates == (0, 2)
    problem = t.problem()
    np.testing.assert_allclose(problem.U0[0, 0], (0.028 + 0.05) * 9.81)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"foo": 1}, "unknown setting 'foo'; valid: .*dt"),
        ({"dt": "fast"}, "dt expects float"),
        ({"dt": -1}, "dt must be a positive"),
        ({"params.M": 0}, "Params.M must be positive"),
        ({"newton": 1}, "group of settings"),
        ({"R": "1,0"}, "R must be > 0"),
        ({"newton.bogus": 1}, "unknown setting 'bogus'"),
        ({"armijo": "lazy"}, "armijo must be"),
    ],
)
def test_bad_overrides(overrides, match):
    with pytest.raises(InputError, match=match):
        get_task("2", overrides)


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(InputError, match="unknown task '7'; valid tasks: 1, 2, doubles"):
        get_task("7")
    assert get_task("step").name == "1" and get_task("smooth").name == "2"


def test_toml_overrides(tmp_path):
    path = tmp_path / "cfg.toml"
    path.write_text('dt = 0.02\nQ = [1, 1, 1, 1, 1, 1, 1, 1]\n[newton]\nmethod = "exact"\n')
    t = get_task("1", load_overrides(path))
    assert t.dt == 0.02 and t.Q == (1,) * 8 and t.newton.method == "exact"
    (tmp_path / "bad.toml").write_text("dt = = 3")
    with pytest.raises(InputError, match="is not valid TOML"):
        load_overrides(tmp_path / "bad.toml")
    with pytest.raises(InputError, match="no such file"):
        load_overrides(tmp_path / "none.toml")
