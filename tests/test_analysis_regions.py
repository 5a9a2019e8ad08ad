"""Statistics by operating region and paired comparisons that count failures (jaxwind.analysis)."""

import json

import numpy as np
import pandas as pd
import pytest

from jaxwind import analysis
from jaxwind.loads import weibull_bin_weights


def _hard_case_study(n=600, seed=0):
    """Two controllers on the same samples: ``fragile`` is 3 % better than ``robust`` on every run it
    survives, but fails in the hardest 40 % of the full-load runs (the highest speed errors of
    ``robust``), and nowhere below 15 m/s."""
    rng = np.random.default_rng(seed)
    wind = rng.uniform(4, 25, n)
    hard = rng.uniform(0, 1, n)
    err = 0.05 + 0.2 * (wind > 15) * hard + 0.01 * rng.uniform(0, 1, n)  # robust's speed error, rad/s
    power = 1e6 * np.minimum(wind / 11.3, 1.0) ** 3
    fails = (wind >= 15) & (hard > 0.6)
    rows = []
    for c in ("robust", "fragile"):
        f = fails if c == "fragile" else np.zeros(n, bool)
        scale = 0.97 if c == "fragile" else 1.0
        rows.append(pd.DataFrame({
            "controller": c, "sample": np.arange(n), "wind_speed": wind,
            "fault_kind": np.where(np.arange(n) % 2, "HL", "none"), "flagged": f, "flag_code": np.where(f, 6, 0),
            "gen_speed_rms_error": np.where(f, np.nan, scale * err),
            "mean_power": np.where(f, np.nan, power * (1.01 if c == "fragile" else 1.0))}))
    return pd.concat(rows, ignore_index=True), fails


def test_operating_regions_split_at_11_and_15_m_s():
    labels = analysis.operating_region([4.0, 10.999, 11.0, 14.999, 15.0, 25.0, np.nan])
    below, near, full = (r[0] for r in analysis.OPERATING_REGIONS)
    assert list(labels) == [below, below, near, near, full, full, ""]
    df = pd.DataFrame({"controller": "a", "sample": range(4), "fault_kind": "none", "flagged": False,
                       "wind_speed": [16.0, 18.0, 20.0, 24.0], "C1": [1.0, 2.0, 3.0, 4.0]})
    assert not analysis.spans_regions(df)
    # one region: no split (the "all" rows only)
    assert set(analysis.summarize_by_region(df, ["C1"]).region) == {"all"}
    df.loc[0, "wind_speed"] = 8.0
    s = analysis.summarize_by_region(df, ["C1"])
    got = s[s.fault_kind == "all"].set_index("region")
    assert analysis.spans_regions(df) and list(got.index) == ["all", below, full]
    assert got.loc[below, "mean"] == 1.0 and got.loc[full, "mean"] == 3.0 and got.loc[full, "n"] == 3
    e = analysis.exceedance_by_region(df, {"C1": 2.5})
    e = e[e.fault_kind == "all"].set_index("region")
    assert e.loc[below, "exceed"] == 0 and e.loc[full, "exceed"] == 2 and e.loc["all", "n"] == 4


def test_failure_aware_differences_reverse_a_comparison_that_drops_the_hard_cases():
    df, fails = _hard_case_study()
    full = analysis.OPERATING_REGIONS[2][0]
    t = analysis.failure_aware_differences(df, ["gen_speed_rms_error"], baseline="robust", n_boot=500)
    row = t[(t.region == full) & (t.fault_kind == "all")].iloc[0]
    # on the valid pairs fragile looks better, and surely so ...
    assert row.mean_difference < 0 and row.ci_high < 0 and row.share_better == 1.0
    # ... counting its failures as the worst value, it is worse, surely so
    assert row.worst_mean_difference > 0 and row.worst_ci_low > 0
    n_full = int(np.sum(df[df.controller == "robust"].wind_speed >= 15))
    assert row.n_pairs == n_full and row.n_dropped == int(fails.sum()) == row.dropped_controller
    assert row.dropped_baseline == 0 and row.n_valid_pairs == n_full - fails.sum()
    # the worst-value figure by hand
    b = df[df.controller == "robust"].set_index("sample")
    o = df[df.controller == "fragile"].set_index("sample")
    m = (b.wind_speed >= 15).to_numpy()
    worst = max(np.nanmax(b.gen_speed_rms_error[m]), np.nanmax(o.gen_speed_rms_error[m]))
    assert row.worst_value == worst
    d = np.where(fails[m], worst, o.gen_speed_rms_error[m]) - b.gen_speed_rms_error[m]
    assert row.worst_mean_difference == pytest.approx(d.mean(), rel=1e-12)
    assert row.worst_ci_low <= d.mean() <= row.worst_ci_high
    # below rated nothing failed: the two figures agree and no pair was dropped
    below = t[(t.region == analysis.OPERATING_REGIONS[0][0]) & (t.fault_kind == "all")].iloc[0]
    assert below.n_dropped == 0 and below.mean_difference == below.worst_mean_difference
    # paired_differences (valid pairs only) is the same valid-pair figure on the pooled set
    p = analysis.paired_differences(df, ["gen_speed_rms_error"], baseline="robust")
    pooled = t[(t.region == "all") & (t.fault_kind == "all")].iloc[0]
    assert p[p.fault_kind == "all"].mean_difference.iloc[0] == pytest.approx(pooled.mean_difference, rel=1e-12)
    # by fault kind too, and the kinds partition the pairs
    kinds = t[(t.region == full) & (t.fault_kind != "all")]
    assert set(kinds.fault_kind) == {"HL", "none"} and kinds.n_pairs.sum() == n_full


def test_higher_is_better_figures_take_the_lowest_value_as_the_worst():
    df, fails = _hard_case_study()
    t = analysis.failure_aware_differences(df, ["mean_power"], baseline="robust", n_boot=200)
    row = t[(t.region == analysis.OPERATING_REGIONS[2][0]) & (t.fault_kind == "all")].iloc[0]
    m = (df[df.controller == "robust"].wind_speed >= 15).to_numpy()
    ok = df[~df.flagged.astype(bool)]
    assert row.worst_value == ok[ok.wind_speed >= 15].mean_power.min()
    assert row.mean_difference > 0 and row.share_better == 1.0  # more power on the pairs it survives
    assert row.worst_mean_difference < row.mean_difference
    assert analysis.worst_values(df[df.wind_speed < 11], ["mean_power", "gen_speed_rms_error"])["mean_power"] \
        == df[df.wind_speed < 11].mean_power.min()
    assert m.sum() == row.n_pairs


def test_failure_rate_difference_is_paired_with_its_interval():
    df, fails = _hard_case_study()
    r = analysis.failure_rate_differences(df, baseline="robust", n_boot=1000)
    full = analysis.OPERATING_REGIONS[2][0]
    row = r[(r.region == full) & (r.fault_kind == "all")].iloc[0]
    n = int(np.sum(df[df.controller == "robust"].wind_speed >= 15))
    assert row.failed == fails.sum() and row.failed_baseline == 0 and row.n_pairs == n
    assert row.rate_difference == pytest.approx(fails.sum() / n, rel=1e-12)
    assert 0 < row.ci_low < row.rate_difference < row.ci_high
    lo, hi = analysis.wilson_interval(fails.sum(), n)
    assert (row.rate_ci_low, row.rate_ci_high) == (pytest.approx(float(lo)), pytest.approx(float(hi)))
    below = r[(r.region == analysis.OPERATING_REGIONS[0][0]) & (r.fault_kind == "all")].iloc[0]
    assert below.rate_difference == 0 and below.ci_low == 0 and below.ci_high == 0
    with pytest.raises(ValueError, match="baseline 'x' is not among"):
        analysis.failure_rate_differences(df, baseline="x")


def test_site_weights_are_the_dlc_rayleigh_bin_masses():
    v = np.array([4.2, 5.5, 5.9, 12.0, 24.9, 30.0])
    w = analysis.site_weights(v)
    centres = np.arange(4, 25, 2)
    mass = weibull_bin_weights(centres, iec_class="I")
    # bins 4 (3-5), 6 (5-7, two runs), 12 and 24 hold runs; 30 m/s is outside every bin
    used = mass[[0, 1, 4, 10]]
    expect = np.array([mass[0], mass[1] / 2, mass[1] / 2, mass[4], mass[10], 0.0]) / used.sum()
    np.testing.assert_allclose(w, expect, rtol=1e-12)
    assert w.sum() == pytest.approx(1.0)
    # a site-weighted paired difference is the weighted mean of the differences
    df, _ = _hard_case_study(n=200)
    base = df[df.controller == "robust"].set_index("sample")
    sw = pd.Series(analysis.site_weights(base.wind_speed.to_numpy()), index=base.index)
    t = analysis.failure_aware_differences(df, ["gen_speed_rms_error"], baseline="robust", weights=sw,
                                           by_fault=False, n_boot=200)
    row = t[t.region == "all"].iloc[0]
    o = df[df.controller == "fragile"].set_index("sample")
    ok = ~o.flagged.to_numpy(bool)
    d = (o.gen_speed_rms_error - base.gen_speed_rms_error).to_numpy()[ok]
    assert row.mean_difference == pytest.approx(np.sum(d * sw[ok]) / sw[ok].sum(), rel=1e-10)


def test_the_report_splits_by_region_and_counts_failures(tmp_path):
    df, fails = _hard_case_study(n=120)
    out = tmp_path / "s"
    out.mkdir()
    df.to_parquet(out / "results.parquet")
    (out / "study.json").write_text(json.dumps({"name": "hard", "samples": 120,
                                                "thresholds": {"gen_speed_rms_error": 0.2},
                                                "randomised": ["wind_speed"]}))
    analysis.write_report(out)
    md = (out / "report.md").read_text()
    assert "Key figures by operating region" in md and "Failure rates against the first controller" in md
    assert "failure = worst value" in md and "Dropped pairs (n)" in md
    aware = pd.read_csv(out / "paired_differences_failure_aware.csv")
    assert set(aware.region) == {"all"} | {r[0] for r in analysis.OPERATING_REGIONS}
    by = pd.read_csv(out / "summary_by_region.csv")
    assert set(by.region) == set(aware.region)
    # one region only: no split in the report
    one = tmp_path / "one"
    one.mkdir()
    df[df.wind_speed >= 15].to_parquet(one / "results.parquet")
    analysis.write_report(one)
    assert "by operating region" not in (one / "report.md").read_text()
    assert not (one / "summary_by_region.csv").exists()
