"""The failure endpoint (metrics.FailureEndpoint, analysis.failure_endpoint), time-to-failure curves
(analysis.survival_curve) and the inference for small and paired data, each against an independent
computation."""

import numpy as np
import pandas as pd
import pytest

import jaxwind as jw
from jaxwind import analysis
from jaxwind.metrics import FailureEndpoint


def _first_hold_time(t, slow, hold_s, dt):
    """The first time at which the running time of consecutive ``slow`` steps exceeds ``hold_s``."""
    run = 0.0
    for ti, s in zip(t, slow):
        run = run + dt if s else 0.0
        if run > hold_s + 1e-9:
            return ti
    return np.nan


@pytest.mark.parametrize("speeds, kind", [((14.0, 20.0), "over"), ((14.0, 8.0), "slow")])
def test_the_engine_records_the_endpoint_times_that_the_trajectory_shows(speeds, kind):
    ep = FailureEndpoint(overspeed=0.03, low_speed_ratio=0.9, low_speed_hold_s=4.0)
    dt = 0.01
    cfg = jw.SimConfig(duration_s=40.0, record_every_s=dt, noise=False, dtype="float64", eval_start_s=5.0, endpoint=ep)
    r = jw.simulate(jw.FixedPitch(pitch_deg=10.0), jw.step_wind((0.0, 10.0), speeds), config=cfg)
    tr = r.trajectory(0)
    rated = float(jw.default_params().generator.rated_gen_speed)
    t = tr.time_s.to_numpy()
    ratio = tr.gen_speed.to_numpy() / rated
    ev = t >= cfg.eval_start_s - 1e-9
    over = np.flatnonzero(ev & (ratio > 1 + ep.overspeed))
    want_over = t[over[0]] if over.size else np.nan
    want_slow = _first_hold_time(t[ev], ratio[ev] < ep.low_speed_ratio, ep.low_speed_hold_s, dt)
    np.testing.assert_allclose(r.metrics["overspeed_time_s"][0], want_over, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(r.metrics["low_speed_time_s"][0], want_slow, atol=1e-9, equal_nan=True)
    # each case shows the event it is built for (the rotor trims at 83 % of rated at 10 deg and 14 m/s)
    assert np.isfinite(want_over) == (kind == "over")
    assert np.isfinite(want_slow)
    # a higher threshold is crossed later, never earlier
    late = jw.simulate(jw.FixedPitch(pitch_deg=10.0), jw.step_wind((0.0, 10.0), speeds),
                       config=cfg.__class__(**{**cfg.__dict__, "endpoint": FailureEndpoint(overspeed=0.3,
                                                                                          low_speed_hold_s=8.0)}))
    if kind == "over":
        assert late.metrics["overspeed_time_s"][0] > r.metrics["overspeed_time_s"][0]
    assert late.metrics["low_speed_time_s"][0] >= r.metrics["low_speed_time_s"][0] + 4.0 - 1e-9


def test_bad_endpoint_values_name_the_field_and_range():
    with pytest.raises(ValueError, match="endpoint field low_speed_ratio must be a number in \\(0, 1\\)"):
        FailureEndpoint(low_speed_ratio=1.2)
    with pytest.raises(ValueError, match="endpoint field low_speed_hold_s must be a number > 0"):
        FailureEndpoint(low_speed_hold_s=-1)
    with pytest.raises(ValueError, match="endpoint must be a jaxwind.metrics.FailureEndpoint"):
        jw.SimConfig(endpoint=0.1)


def test_failure_endpoint_takes_the_first_event_and_the_low_speed_only_in_full_load():
    df = pd.DataFrame({
        "controller": ["a"] * 5,
        "wind_speed": [20.0, 20.0, 8.0, 20.0, 12.0],
        "flagged": [True, False, False, False, False],
        "flag_time_s": [300.0, np.nan, np.nan, np.nan, np.nan],
        "overspeed_time_s": [200.0, np.nan, np.nan, np.nan, 50.0],
        "low_speed_time_s": [np.nan, 700.0, 90.0, np.nan, 10.0],
    })
    out = analysis.failure_endpoint(df, duration_s=1400.0)
    assert out.failed.tolist() == [True, True, False, False, True]
    np.testing.assert_array_equal(out.failure_time_s.to_numpy(), [200.0, 700.0, np.nan, np.nan, 50.0])
    assert out.failure_cause.tolist() == ["over-speed", "held below rated", "", "", "over-speed"]
    np.testing.assert_array_equal(out.observed_s.to_numpy(), [200.0, 700.0, 1400.0, 1400.0, 50.0])
    with pytest.raises(ValueError, match="lack the endpoint's time columns"):
        analysis.failure_endpoint(df.drop(columns=["overspeed_time_s"]), 1400.0)


def _km_by_hand(t, e, grid):
    """The product-limit estimate and Greenwood's log-log interval, written out."""
    times = np.unique(t[e])
    s, v = 1.0, 0.0
    sf, var = {}, {}
    for u in times:
        n = np.sum(t >= u)
        d = np.sum((t == u) & e)
        s *= 1 - d / n
        v += d / (n * (n - d)) if n > d else np.inf
        sf[u], var[u] = s, v
    out = []
    for g in grid:
        past = times[times <= g]
        if past.size == 0:
            out.append((1.0, 1.0, 1.0))
            continue
        u = past[-1]
        S, V = sf[u], var[u]
        if S <= 0 or S >= 1:
            out.append((S, np.nan, np.nan))
            continue
        se = np.sqrt(V) / abs(np.log(S))
        z = 1.959963984540054
        out.append((S, S ** np.exp(z * se), S ** np.exp(-z * se)))
    return np.array(out)


def test_survival_curve_is_the_kaplan_meier_estimate_with_greenwood_log_log_intervals():
    rng = np.random.default_rng(4)
    n = 200
    fail_t = rng.exponential(2000.0, n)
    horizon = np.where(rng.random(n) < 0.5, 1400.0, 3600.0)  # two horizons pooled
    t = np.minimum(fail_t, horizon)
    e = fail_t <= horizon
    grid = np.array([100.0, 700.0, 1400.0, 2500.0, 3500.0])
    km = analysis.survival_curve(t, e, grid)
    ref = _km_by_hand(t, e, grid)
    np.testing.assert_allclose(km.survival, ref[:, 0], rtol=1e-12)
    np.testing.assert_allclose(km.ci_low, ref[:, 1], rtol=1e-9)
    np.testing.assert_allclose(km.ci_high, ref[:, 2], rtol=1e-9)
    np.testing.assert_allclose(km.failed_share, 1 - ref[:, 0], rtol=1e-12)
    # one horizon: the share failed by it is the plain proportion
    t1, e1 = np.minimum(fail_t, 1400.0), fail_t <= 1400.0
    assert analysis.survival_curve(t1, e1, [1400.0]).failed_share.iloc[0] == pytest.approx(e1.mean(), abs=1e-12)
    # past the last follow-up the estimate is undefined
    assert np.isnan(analysis.survival_curve(t1, e1, [2000.0]).survival.iloc[0])
    # no failure: survival 1, the lower bound that of no event in n
    none = analysis.survival_curve(np.full(50, 600.0), np.zeros(50, bool), [600.0])
    assert none.survival.iloc[0] == 1.0 and none.ci_low.iloc[0] == pytest.approx(0.05 ** (1 / 50))


def test_survival_table_counts_failures_by_each_time_per_controller_and_region():
    df = pd.DataFrame({"controller": ["a"] * 4 + ["b"] * 4, "wind_speed": [8, 20, 20, 20] * 2,
                       "failed": [False, True, True, False, False, False, True, False],
                       "observed_s": [1400, 300, 1000, 1400, 1400, 1400, 2000, 3600]}).astype({"observed_s": float})
    tab = analysis.survival_table(df, [500.0, 1400.0])
    full = tab[(tab.controller == "a") & (tab.region == "full load (>= 15 m/s)")]
    assert full.failed_by_time.tolist() == [1, 2]
    np.testing.assert_allclose(full.failed_share, [1 / 3, 2 / 3])
    b = tab[(tab.controller == "b") & (tab.region == "all")]
    assert b.failed_by_time.tolist() == [0, 0] and np.allclose(b.failed_share, 0.0)


def test_exact_mcnemar_of_four_discordant_pairs_one_way_is_p_0125():
    a = np.array([True] * 4 + [False] * 40 + [True] * 3)
    b = np.array([False] * 4 + [False] * 40 + [True] * 3)
    r = analysis.paired_failure_test(a, b)
    assert (r["a_only"], r["b_only"], r["both"], r["n_pairs"]) == (4, 0, 3, 47)
    assert r["p_exact"] == pytest.approx(0.125, abs=1e-12)  # 2 * 0.5**4
    assert r["difference"] == pytest.approx(4 / 47)
    assert r["ci_low"] < 0 < r["ci_high"]  # not significant, as the test says


def test_the_paired_interval_excludes_zero_exactly_where_the_exact_test_rejects():
    from math import comb

    for ao in range(0, 16):
        for bo in range(0, 16):
            a = np.r_[np.ones(ao, bool), np.zeros(bo, bool), np.zeros(30, bool)]
            b = np.r_[np.zeros(ao, bool), np.ones(bo, bool), np.zeros(30, bool)]
            r = analysis.paired_failure_test(a, b)
            m = ao + bo
            p = 1.0 if m == 0 else min(1.0, 2 * sum(comb(m, k) for k in range(min(ao, bo) + 1)) / 2**m)
            assert r["p_exact"] == pytest.approx(p, rel=1e-9), (ao, bo)
            assert (r["ci_low"] > 0 or r["ci_high"] < 0) == (p <= 0.05), (ao, bo)


def test_cluster_bootstrap_resamples_whole_clusters():
    rng = np.random.default_rng(0)
    means = rng.normal(size=30)
    v = np.repeat(means, 5) + 0.0  # five runs per plant, identical within the plant
    c = np.repeat(np.arange(30), 5)
    m, lo, hi, k = analysis.cluster_bootstrap_mean(v, c, n_boot=500, seed=3)
    m1, lo1, hi1, k1 = analysis.cluster_bootstrap_mean(means, np.arange(30), n_boot=500, seed=3)
    assert k == 30 and k1 == 30
    assert (m, lo, hi) == pytest.approx((m1, lo1, hi1), rel=1e-12)  # the 150 runs hold 30 independent values
    # treating the 150 runs as independent would claim an interval about sqrt(5) narrower
    _, nlo, nhi = analysis.bootstrap_mean(v, 500, np.random.default_rng(3))
    assert (hi - lo) / (nhi - nlo) > 1.8


def test_small_sample_intervals():
    from scipy import stats

    x = np.array([0.3, -0.1, 0.5, 0.2, 0.9, 0.4])
    m, lo, hi = analysis.small_sample_interval(x, "t")
    ref = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert (lo, hi) == pytest.approx(ref, rel=1e-12) and m == pytest.approx(x.mean())
    m, lo, hi = analysis.small_sample_interval(x, "bca")
    assert lo < m < hi and lo > x.min() - 1e-12 and hi < x.max() + 1e-12
    with pytest.raises(ValueError, match="method must be 't' or 'bca'"):
        analysis.small_sample_interval(x, "percentile")
