"""The files a tuning run writes: ``tune_history.csv`` (every evaluation of every method: its
forward-equivalents, wall time, training risk and, for the gradient, the batch size, the SNR and the
gradient check), ``tune_evaluation.csv``, ``tune_differences.csv``, ``tuned.json`` and
``tune_convergence.png``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import _io

CHECKPOINTS = (50, 100)
KEEP = ("controller", "parameters", "start", "tuned", "tuned_unscreened", "returned", "screen", "budget_fe",
        "budget_simulations", "backward_cost_fe", "backward_cost", "forward_s", "step_rule", "segment_s",
        "gradient_check", "gradient_start", "gradient_train_turbines", "gradient_options", "train_samples",
        "holdout_samples", "horizons_s", "holdout_duration_s", "faults_end_within_horizon", "latest_fault_end_s",
        "wall_s")


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(f"not JSON serialisable: {type(v)}")


def write_tuning(result, out: Path):
    out.mkdir(parents=True, exist_ok=True)
    _io.write_text(out / "tune_history.csv", result["history"].to_csv(index=False))
    _io.write_text(out / "tune_evaluation.csv", result["evaluation"].to_csv(index=False))
    _io.write_text(out / "tune_differences.csv", result["differences"].to_csv(index=False))
    _io.write_text(out / "tuned.json", json.dumps({k: result.get(k) for k in KEEP}, indent=2, default=_json_default))
    plot_convergence(result, out / "tune_convergence.png")


def plot_convergence(result, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = result["history"]
    ev = result["evaluation"].set_index("design")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for m, g in h.groupby("method", sort=False):
        g = g[g.comparable.astype(bool) & np.isfinite(g.risk)]
        if len(g):
            ax[0].plot(g.simulations, np.minimum.accumulate(g.risk.to_numpy()), "-", drawstyle="steps-post", label=m)
        pts = [(0.0, ev.loc["start", "risk"])] + [(h.simulations.max() * f / 100, ev.loc[f"{m}@{f}", "risk"])
                                                  for f in CHECKPOINTS if f"{m}@{f}" in ev.index]
        ax[1].plot(*zip(*pts), "o-", label=m)
    start_train = h[h.phase == "start"].risk.iloc[0] if (h.phase == "start").any() else np.nan
    for a, r0 in zip(ax, (start_train, ev.loc["start", "risk"])):
        a.axhline(r0, color="k", lw=0.8, ls=":", label="start (defaults)")
        a.set_xlabel("forward-equivalents used (backward passes at their measured c_b)")
    ax[0].set_ylabel("training risk R, best so far (-)")
    ax[1].set_ylabel("held-out risk R of the best so far (-)")
    ax[0].set_title("training batch (the gradient's final batch size)")
    ax[1].set_title("held-out batch")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    _io.save_figure(fig, path, dpi=110)
    plt.close(fig)
