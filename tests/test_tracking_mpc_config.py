"""tracking.horizon and tracking.terminal_scale reach the MPC (quadmj.runs.prepare)."""

import numpy as np
import pytest

from quadmj.errors import InputError
from quadmj.mpc import MPCSettings
from quadmj.runs import TrackSettings, prepare, simulate
from quadmj.tasks import get_task


def _prepare(overrides, **kw):
    return prepare(
        get_task("2", overrides), TrackSettings(controller="mpc", ics=(), duration=1.0, **kw)
    )


def test_horizon_and_terminal_scale_reach_the_mpc():
    base = _prepare({})
    p = _prepare({"tracking.horizon": "12", "tracking.terminal_scale": "3"})
    assert base.settings.mpc.horizon == 20 and p.settings.mpc.horizon == 12
    TT = base.design.TT
    assert len(base.design.u_ref) == TT - 1 + 20  # padded by the horizon
    assert len(p.design.u_ref) == TT - 1 + 12
    # the terminal weight is 3 x the LQR cost-to-go; the LQR gains are untouched
    same = _prepare({"tracking.horizon": "12"})
    assert p.settings.mpc.terminal_scale == 3.0 and same.settings.mpc.terminal_scale == 1.0
    np.testing.assert_array_equal(p.design.K, same.design.K)
    from quadmj.mpc import MPCProblem

    a, b = MPCProblem(same.design, same.settings.mpc), MPCProblem(p.design, p.settings.mpc)
    np.testing.assert_allclose(b.terminal, 3.0 * a.terminal, rtol=1e-12)
    # and the closed loop differs (the MPC really uses the terminal weight)
    a, b = simulate(same).closed_loop, simulate(p).closed_loop
    assert np.abs(a.u - b.u).max() > 1e-6


def test_lqr_ignores_terminal_scale_and_explicit_horizon_conflicts():
    task = get_task("2", {"tracking.terminal_scale": "5"})
    lqr = prepare(task, TrackSettings(controller="lqr", ics=(), duration=0.5))
    ref = prepare(get_task("2"), TrackSettings(controller="lqr", ics=(), duration=0.5))
    np.testing.assert_array_equal(lqr.design.K, ref.design.K)
    # an explicit MPCSettings horizon wins over the default tracking.horizon ...
    p = prepare(get_task("2"), TrackSettings(controller="mpc", ics=(), mpc=MPCSettings(horizon=8)))
    assert p.settings.mpc.horizon == 8
    # ... and two different explicit horizons are an input error
    with pytest.raises(InputError, match="horizon is given twice"):
        prepare(
            get_task("2", {"tracking.horizon": "12"}),
            TrackSettings(controller="mpc", ics=(), mpc=MPCSettings(horizon=8)),
        )


def test_sweep_specs_take_tracking_tables(tmp_path):
    """A [tracking] table in --config, and [set.tracking] in a campaign TOML, reach the
    campaign's designs."""
    from quadmj.campaign.evaluate import prepare_all
    from quadmj.campaign.spec import CampaignSpec, load_spec_file
    from quadmj.tasks import load_overrides

    cfg = tmp_path / "w.toml"
    cfg.write_text("[tracking]\nQ = [1, 2, 3, 4, 5, 6, 7, 8]\nR = [1, 3]\nQi = [10, 20]\n")
    spec = CampaignSpec(controllers=("lqr",), samples=1, overrides=load_overrides(cfg))
    w = prepare_all(spec)["lqr"].design.weights
    assert (w.Q, w.R, w.Qi) == ((1, 2, 3, 4, 5, 6, 7, 8), (1, 3), (10, 20))
    camp = tmp_path / "c.toml"
    camp.write_text('controllers = "lqr"\nsamples = 1\n[set.tracking]\nQi = [10, 20]\n')
    spec2, _ = load_spec_file(camp)
    assert spec2.task_object().tracking.Qi == (10.0, 20.0)
