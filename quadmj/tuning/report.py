"""The outputs of ``quadmj tune``: ``tuned.toml`` and the plots.

tuned.toml                 the best weights as a ``[tracking]`` table (``quadmj track
                           --config tuned.toml``, ``quadmj sweep --config tuned.toml``)
optimization_history.png   each trial's training score and the best so far (Optuna's
                           ``plot_optimization_history``, matplotlib)
param_importances.png      fANOVA importances of the parameters for the score (Optuna's
                           ``plot_param_importances``; needs >= 2 complete trials)
error_cdf.png              held-out campaign: empirical CDF of the runs' RMS position
                           error, starting vs tuned weights (diverged runs at the cap)
"""

from __future__ import annotations

import pathlib
import warnings

import numpy as np

from quadmj.io import atomic_path

__all__ = ["write_plots", "write_tuned_toml"]


def _toml_list(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def write_tuned_toml(path: pathlib.Path, config, summary: dict) -> pathlib.Path:
    """The best weights as a ``[tracking]`` table, with a comment saying where from."""
    b, t = summary["baseline"], summary["tuned"]
    lines = [
        f"# quadmj tune: best trial #{summary['best_trial']} of {summary['trials']['total']} "
        f"({summary['description']})",
        f"# held-out score {b['score']:.4g} (start) -> {t['score']:.4g} (tuned); success "
        f"{b['success_rate']:.0%} -> {t['success_rate']:.0%}",
        "# use: quadmj track --config tuned.toml   /   quadmj sweep --config tuned.toml",
        "[tracking]",
        f"Q = {_toml_list(config.Q)}",
        f"R = {_toml_list(config.R)}",
        f"Qi = {_toml_list(config.Qi)}",
    ]
    if config.QT:
        lines.append(f"QT = {_toml_list(config.QT)}")
    lines += [
        f"horizon = {int(config.horizon)}",
        f"terminal_scale = {float(config.terminal_scale)!r}",
    ]
    with atomic_path(path, ".toml") as tmp:
        pathlib.Path(tmp).write_text("\n".join(lines) + "\n")
    return path


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return path


def write_plots(out: pathlib.Path, study, val: dict, spec) -> dict[str, pathlib.Path]:
    """The three figures (module docstring); name -> path. A figure Optuna cannot draw yet
    (too few complete trials) is left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna.visualization.matplotlib as ovm

    from quadmj.tuning.score import E_CAP, _capped_error

    files: dict[str, pathlib.Path] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, draw in (
            ("optimization_history", ovm.plot_optimization_history),
            ("param_importances", ovm.plot_param_importances),
        ):
            try:
                ax = draw(study)
            except (ValueError, RuntimeError, ZeroDivisionError):
                continue
            ax = np.ravel(ax)[0] if isinstance(ax, np.ndarray) else ax
            fig = ax.figure
            fig.set_size_inches(7.0, 4.6)
            loc = next((k for k in ("left", "center") if ax.get_title(loc=k)), "center")
            ax.set_title(f"{ax.get_title(loc=loc)}: task {spec.task}, {spec.controller}", loc=loc)
            fig.tight_layout()
            files[name] = _save(fig, out / f"{name}.png")
            plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, (s, rows) in val.items():
        e = np.sort([_capped_error(r) for r in rows])
        ax.step(e, np.arange(1, len(e) + 1) / len(e), where="post",
                label=f"{label}: score {s.score:.3g}, {s.success_rate:.0%} tracked")  # fmt: skip
    ax.axvline(E_CAP, color="k", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("RMS position error of a run [m] (diverged: 1 m)")
    ax.set_ylabel("share of held-out runs")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(
        f"Task {spec.task}, {spec.controller}: held-out error CDF ({spec.val_samples} scenarios)"
    )
    fig.tight_layout()
    files["error_cdf"] = _save(fig, out / "error_cdf.png")
    plt.close(fig)
    return files
