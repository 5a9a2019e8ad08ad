"""The tuning benchmark's stored figures of issue 34 recomputed from the files they come from: ``c_b``
of each variant from its timed calls, and the defaults run's budget, gradient check and batch sizes
from its ``tune_history.csv`` and ``tuned.json``."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

RESULTS = Path(__file__).resolve().parents[1] / "studies" / "results" / "tuning_benchmark"


def test_stored_backward_costs_are_the_ratio_of_the_medians_of_their_timed_calls():
    f = RESULTS / "costs.csv"
    if not f.exists():
        pytest.skip("costs.csv not stored")
    d = pd.read_csv(f)
    assert {"plain", "clipped 3", "smoothed 0.2", "float64", "segments 20 s"} <= set(d.variant)
    if "mode" in d:  # every variant of the IBC in both modes of the gradient
        ibc = d[d.controller == "ibc"]
        assert (ibc.groupby("variant")["mode"].apply(set) == {"forward", "reverse"}).all()
    for _, r in d.iterrows():
        tf, tg = json.loads(r.forward_times_s), json.loads(r.gradient_times_s)
        assert len(tf) == len(tg) == r.calls >= 5
        assert r.c_b == pytest.approx(max(np.median(tg) / np.median(tf) - 1.0, 0.0), rel=2e-3)  # times stored rounded


@pytest.mark.parametrize("part", ["defaults"])
def test_stored_tune_runs_count_every_evaluation_and_record_their_choices(part):
    dd = RESULTS / part
    if not (dd / "tuned.json").exists():
        pytest.skip(f"{part}/ not stored")
    j = json.loads((dd / "tuned.json").read_text())
    h = pd.read_csv(dd / "tune_history.csv")
    g = h[h.method == "gradient"]
    assert j["budget_fe"] == pytest.approx(h.forward_equivalents.max())
    assert (np.diff(g.forward_equivalents) > 0).all()  # every evaluation of the gradient costs budget
    starts = g[g.phase.isin(["start", "multistart"])]
    assert len(starts) == j["gradient_options"]["starts"]
    best = starts.loc[starts.risk.idxmin()]
    assert j["gradient_start"] == pytest.approx({k: best[k] for k in j["parameters"]})
    gc = j["gradient_check"]
    cos = {(c["gradient_dtype"], c["segment_s"]): c["cosine"] for c in gc["candidates"]}
    assert cos[(gc["gradient_dtype"], gc["segment_s"])] == pytest.approx(gc["cosine"])
    assert gc["passed"] == (gc["cosine"] >= gc["threshold"])
    steps = g[g.phase == "step"]
    assert np.isfinite(steps.snr).all() and (np.diff(steps.train_turbines) >= 0).all()
    assert j["gradient_train_turbines"] == steps.train_turbines.iloc[-1] <= j["train_samples"]
    used = h.groupby("method").forward_equivalents.max()
    assert (used <= used["gradient"] + 1e-9).all()  # no method had more budget than the gradient
    assert j["backward_cost"]["c_b"] == pytest.approx(
        max(np.median(j["backward_cost"]["gradient_times_s"]) / np.median(j["backward_cost"]["forward_times_s"]) - 1, 0))


def test_the_high_dimensional_comparison_is_its_stored_runs():
    """``highdim/``: every budget is a multiple of the gradient's (its evaluations times ``1 + c_b``), no
    run spent more than its budget, each run's held-out risk is the mean of its turbines' stored risks,
    and the summary's paired differences against the gradient at 1x are recomputed from the runs with
    Student's t (scipy), independently of ``jaxwind.analysis``."""
    from scipy import stats

    dd = RESULTS / "highdim"
    if not (dd / "summary.csv").exists():
        pytest.skip("highdim/ not stored")
    runs, sm = pd.read_parquet(dd / "runs.parquet"), pd.read_csv(dd / "summary.csv")
    meta = json.loads((dd / "meta.json").read_text())
    z = meta["sizes"]
    b1 = z["gradient_evaluations"] * (1.0 + meta["c_b"])
    assert meta["budgets_fe"] == pytest.approx([m * b1 for m in z["multiples"]])
    assert (runs.fe_used <= runs.budget_fe + 1e-6).all()
    g = runs[runs.method == "gradient"]
    assert len(g) == z["repetitions"] and (g.evaluations == z["gradient_evaluations"]).all()
    assert set(runs.method) == {"gradient", "random", "cma-local", "tpe"}
    turb = pd.read_parquet(dd / "holdout_turbines.parquet")
    per_design = turb.groupby("design").risk.mean()
    # the designs are stored in the order of the runs before the gradient's repeated budgets were dropped
    hold = np.sort(runs.held_out_risk.to_numpy())
    assert np.all(np.min(np.abs(per_design.to_numpy()[None, :] - hold[:, None]), axis=1) < 1e-5 * np.abs(hold).max())
    g1 = g.set_index("repetition").held_out_risk
    for _, r in sm[sm.method != "gradient"].iterrows():
        v = runs[(runs.method == r.method) & np.isclose(runs.budget_multiple, r.budget_multiple)]
        d = (v.set_index("repetition").held_out_risk - g1).dropna().to_numpy()
        half = stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size)
        assert r.diff_vs_gradient_1x == pytest.approx(d.mean(), abs=1e-9)
        assert (r.ci_low_gradient, r.ci_high_gradient) == pytest.approx((d.mean() - half, d.mean() + half), abs=1e-9)
        assert r.gradient_lower == int((d > 1e-12).sum())
