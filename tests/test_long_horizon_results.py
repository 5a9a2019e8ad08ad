"""The long-horizon studies' stored tables re-derive from their own per-run tables, computed here
independently of jaxwind.analysis (the exact McNemar test from scipy's binomial test, the Kaplan-Meier
estimate written out, the regulated share counted from the runs)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parent.parent
ABL = ROOT / "studies" / "results" / "ablation_long"
CD = ROOT / "studies" / "results" / "control_direction"
FULL = "full load (>= 15 m/s)"


def _region_mask(v, region):
    lo, hi = {"below rated (< 11 m/s)": (0, 11), "near rated (11-15 m/s)": (11, 15), FULL: (15, np.inf),
              "all": (-np.inf, np.inf)}[region]
    return (v >= lo) & (v < hi)


@pytest.fixture(scope="module")
def ablation_runs():
    if not (ABL / "runs.parquet").exists():
        pytest.skip("the long-horizon ablation has no stored per-run table")
    return pd.read_parquet(ABL / "runs.parquet")


def test_the_endpoint_is_the_first_of_its_events_in_every_stored_run(ablation_runs):
    df = ablation_runs
    v = df.wind_speed.to_numpy(float)
    flag_t = np.where(df.flagged.to_numpy(bool), df.flag_time_s.to_numpy(float), np.inf)
    over_t = np.nan_to_num(df.overspeed_time_s.to_numpy(float), nan=np.inf)
    slow_t = np.where(v >= 15.0, np.nan_to_num(df.low_speed_time_s.to_numpy(float), nan=np.inf), np.inf)
    first = np.minimum(np.minimum(flag_t, over_t), slow_t)
    np.testing.assert_array_equal(df.failed.to_numpy(bool), np.isfinite(first))
    ft = df.failure_time_s.to_numpy(float)
    np.testing.assert_allclose(ft[np.isfinite(first)], first[np.isfinite(first)], rtol=1e-6)
    # an over-speed failure time is one where the run's maximum over-speed exceeded 10 %
    over = df.failure_cause.astype(str) == "over-speed"
    assert (df.max_overspeed[over & ~df.flagged].astype(float) > 0.10 - 1e-6).all()


def test_the_endpoint_counts_and_exact_tests_follow_from_the_runs(ablation_runs):
    df = ablation_runs
    ep = pd.read_csv(ABL / "endpoint.csv")
    for _, r in ep.iterrows():
        g = df[(df.horizon_s == r.horizon_s) & (df.controller == r.controller)]
        g = g[_region_mask(g.wind_speed.to_numpy(float), r.region)]
        assert (len(g), int(g.failed.sum())) == (int(r.n), int(r.failed)), (r.controller, r.region, r.horizon_s)
    mc = pd.read_csv(ABL / "mcnemar.csv")
    for _, r in mc.iterrows():
        h = df[df.horizon_s == r.horizon_s]
        b = h[h.controller == r.baseline].set_index("sample")
        o = h[h.controller == r.controller].set_index("sample").loc[b.index]
        m = _region_mask(b.wind_speed.to_numpy(float), r.region)
        fa, fb = o.failed.to_numpy(bool)[m], b.failed.to_numpy(bool)[m]
        a_only, b_only = int(np.sum(fa & ~fb)), int(np.sum(fb & ~fa))
        assert (a_only, b_only) == (int(r.a_only), int(r.b_only))
        p = 1.0 if a_only + b_only == 0 else stats.binomtest(a_only, a_only + b_only, 0.5).pvalue
        assert r.p_exact == pytest.approx(p, rel=1e-9, abs=1e-15)


def test_the_survival_shares_follow_from_the_runs(ablation_runs):
    df = ablation_runs
    long = df[df.horizon_s == 3600.0]
    surv = pd.concat([long, df[(df.horizon_s == 1400.0) & ~df["sample"].isin(set(long["sample"]))]])
    sv = pd.read_csv(ABL / "survival.csv")
    for _, r in sv[sv.region.isin(["all", FULL])].iterrows():
        g = surv[(surv.controller == r.controller)]
        g = g[_region_mask(g.wind_speed.to_numpy(float), r.region)]
        t, e = g.observed_s.to_numpy(float), g.failed.to_numpy(bool)
        if r.time_s > t.max():  # past every run's follow-up the estimate is undefined
            assert np.isnan(r.failed_share) and r.at_risk == 0
            continue
        s = 1.0
        for u in np.unique(t[e & (t <= r.time_s)]):  # the product-limit estimate, written out
            s *= 1.0 - np.sum((t == u) & e) / np.sum(t >= u)
        assert r.failed_share == pytest.approx(1.0 - s, abs=1e-9), (r.controller, r.region, r.time_s)
        if r.time_s <= 1400.0:  # nobody is censored before 1,400 s: the plain share
            assert r.failed_share == pytest.approx(np.mean(e & (t <= r.time_s)), abs=1e-9)


def test_the_control_direction_shares_follow_from_the_runs():
    if not (CD / "runs.parquet").exists():
        pytest.skip("the control-direction study has no stored per-run table")
    df = pd.read_parquet(CD / "runs.parquet")
    sh = pd.read_csv(CD / "shares.csv")
    for _, r in sh.iterrows():
        g = df[(df.controller == r.controller) & (df.direction == r.direction) & (df.rate_max_deg_s == r["rate limit (deg/s)"])]
        ok = (~g.flagged.astype(bool)) & (g.max_overspeed.astype(float) <= 0.10) & (g.min_speed_ratio.astype(float) >= 0.90)
        assert (len(g), int(ok.sum())) == (int(r.runs), int(r.regulated)), (r.controller, r.direction)
        if "crossings" in g and g.crossings.notna().any():
            assert int((g.crossings > 2).sum()) == int(r["runs > 2 crossings"])
    sys.path.insert(0, str(ROOT / "studies"))
    import control_direction

    xi0 = 30 * np.pi
    assert "crossings" in df, "the stored runs lack the search's columns (control_direction.derive)"
    adaptive = df[df.crossings.notna()]
    # the crossings are the zeros of cos between xi0 and xi_final
    xi_f = xi0 + adaptive.xi_drift_final.to_numpy(float)
    small = xi_f < 1e4  # where float32 keeps xi to far better than pi
    want = np.floor((xi_f - np.pi / 2) / np.pi) - np.floor((xi0 - np.pi / 2) / np.pi)
    np.testing.assert_array_equal(adaptive.crossings.to_numpy(float)[small], want[small])
    assert control_direction.nussbaum_crossings(xi0, xi0 + np.pi) == 1
