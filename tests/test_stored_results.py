"""Stored study results agree with their own per-run tables (a summary that a referee re-derives
from ``runs.parquet`` must come out as stored)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
MC10K = ROOT / "studies" / "results" / "mc_10k"


@pytest.mark.skipif(not (MC10K / "runs.parquet").exists(), reason="mc_10k has no stored per-run table")
def test_mc_10k_summary_follows_from_its_runs():
    runs = pd.read_parquet(MC10K / "runs.parquet")
    flags = pd.read_csv(MC10K / "by_controller.csv").set_index("controller")
    assert len(runs) == int(flags.n.sum())
    counts = runs.groupby("controller").flagged.agg(["size", "sum"])
    for ctrl, r in flags.iterrows():
        assert int(counts.loc[ctrl, "size"]) == int(r.n) and int(counts.loc[ctrl, "sum"]) == int(r.flagged), ctrl
    # every controller ran the same samples (common random numbers)
    samples = runs.groupby("controller")["sample"].apply(lambda s: tuple(sorted(s)))
    assert samples.nunique() == 1
    pairs = pd.read_csv(MC10K / "paired_differences_against_the_IBC.csv")
    base = runs[runs.controller == "ibc"].set_index("sample")
    for _, p in pairs.iterrows():
        other = runs[runs.controller == p.controller].set_index("sample")
        both = (~other.flagged) & (~base.flagged.reindex(other.index))
        d = (other[p.figure] - base[p.figure].reindex(other.index))[both].astype(float)
        assert int(both.sum()) == int(p.n_pairs), (p.controller, p.figure)
        # the per-run table is stored in float32: its mean matches to the rounding of its values
        scale = float(np.abs(other[p.figure][both]).mean()) + 1e-300
        assert abs(d.mean() - p.mean_difference) <= 1e-6 * scale + 1e-9 * abs(p.mean_difference), (p.controller, p.figure)
        assert p.ci_low <= p.mean_difference <= p.ci_high


# --------------------------------------------------------------------------------------------
# Model uncertainty: the failures, the exact tests, the regressions and the equivalence test
# --------------------------------------------------------------------------------------------
MU = ROOT / "studies" / "results" / "model_uncertainty"
PR = ROOT / "studies" / "results" / "paper_reproduction"
FULL, NEAR = "full load (>= 15 m/s)", "near rated (11-15 m/s)"
_mu_stored = pytest.mark.skipif(not (MU / "effects.csv").exists(), reason="no stored model-uncertainty regressions")


def _mu_runs():
    return pd.read_parquet(MU / "runs.parquet")


def _region(w):
    w = np.asarray(w, float)
    return np.where(w >= 15.0, FULL, np.where(w >= 11.0, NEAR, "below"))


@_mu_stored
def test_model_uncertainty_endpoint_follows_from_the_event_times():
    runs = _mu_runs()
    # the endpoint written out: a flag, an over-speed time, or (full load) a low-speed hold time
    failed = (runs.flagged.to_numpy(bool) | np.isfinite(runs.overspeed_time_s.to_numpy(float))
              | ((_region(runs.wind_speed) == FULL) & np.isfinite(runs.low_speed_time_s.to_numpy(float))))
    np.testing.assert_array_equal(runs.failed.to_numpy(bool), failed)
    assert "xi_drift_margin_s" in runs and runs.plant_id.nunique() == json.loads((MU / "meta.json").read_text())["plants"]
    # a plant's parameters are the same on every one of its perturbed runs
    pert = runs[runs.plant == "perturbed"]
    par = [c for c in runs.columns if c.startswith("turbine.")]
    assert (pert.groupby("plant_id")[par].nunique() == 1).all().all()


@_mu_stored
def test_model_uncertainty_exact_mcnemar_recomputed():
    from scipy import stats

    runs = _mu_runs()
    stored = pd.read_csv(MU / "failure_by_region.csv")
    pert = runs[runs.plant == "perturbed"].set_index(["controller", "sample"]).sort_index()
    nom = runs[runs.plant == "nominal"].set_index(["controller", "sample"]).sort_index()
    region = _region(pert.wind_speed)
    for _, r in stored.iterrows():
        sel = (pert.index.get_level_values(0) == r.controller) & ((region == r.region) if r.region != "all" else True)
        a = pert.failed.to_numpy(bool)[sel]
        b = nom.failed.reindex(pert.index[sel]).to_numpy(bool)
        ao, bo = int(np.sum(a & ~b)), int(np.sum(~a & b))
        assert (ao, bo, int(a.sum()), int(sel.sum())) == (r["perturbed only"], r["nominal only"], r.failed, r.runs), \
            (r.controller, r.region)
        p = stats.binomtest(ao, ao + bo, 0.5).pvalue if ao + bo else 1.0
        assert r.p_exact == pytest.approx(p, rel=1e-9), (r.controller, r.region)


def _design(rows, scales):
    cols = {}
    for s in scales.itertuples():
        x = rows[s.column].to_numpy(float)
        x = np.log10(x) if s.transform == "log10" else x
        cols[s.term] = (x - s.mean) / s.sd
    X = pd.DataFrame(cols, index=rows.index)
    for c in sorted(set(rows.turbulence.astype(str)))[1:]:
        X[f"turbulence {c}"] = (rows.turbulence.astype(str) == c).to_numpy(float)
    return X


@_mu_stored
def test_model_uncertainty_regression_coefficients_recomputed():
    runs = _mu_runs()
    eff = pd.read_csv(MU / "effects.csv", keep_default_na=False, na_values=[""])
    scales = pd.read_csv(MU / "scales.csv")
    pert = runs[runs.plant == "perturbed"]
    # the standardisation from the drawn plants
    first = pert[pert.controller == pert.controller.iloc[0]]
    for s in scales.itertuples():
        x = first[s.column].to_numpy(float)
        x = np.log10(x) if s.transform == "log10" else x
        assert (s.mean, s.sd) == pytest.approx((x.mean(), x.std(ddof=1)), rel=1e-9)
    # the linear fit of the RMS speed error in full load: least squares and the clustered sandwich by hand
    fits = eff[(eff.outcome == "RMS speed error") & (eff.region == FULL) & (eff.status == "fit")]
    ctrl = fits.controller.iloc[0]
    rows = pert[(pert.controller == ctrl) & (_region(pert.wind_speed) == FULL) & ~pert.failed.to_numpy(bool)]
    X = _design(rows, scales)
    A = np.column_stack([np.ones(len(rows)), X.to_numpy()])
    y = rows.gen_speed_rms_error.to_numpy(float)
    beta = np.linalg.lstsq(A, y, rcond=None)[0]
    u = y - A @ beta
    g = rows.plant_id.to_numpy()
    bread = np.linalg.inv(A.T @ A)
    meat = sum(np.outer(A[g == k].T @ u[g == k], A[g == k].T @ u[g == k]) for k in np.unique(g))
    G, N, K = len(np.unique(g)), len(y), A.shape[1]
    se = np.sqrt(np.diag(bread @ meat @ bread * G / (G - 1) * (N - 1) / (N - K)))
    got = fits[fits.controller == ctrl].set_index("term")
    for j, term in enumerate(["intercept", *X.columns]):
        assert got.loc[term, "estimate"] == pytest.approx(beta[j], rel=1e-6, abs=1e-9), term
        assert got.loc[term, "se"] == pytest.approx(se[j], rel=1e-6), term
    # a logistic fit of the failure, where one was made: refit with statsmodels from the stored table
    import statsmodels.api as sm

    lf = eff[(eff.outcome == "failure") & (eff.status == "fit") & (eff.region != "all")]
    for (ctrl, region), got in list(lf.groupby(["controller", "region"]))[:2]:
        rows = pert[(pert.controller == ctrl) & (_region(pert.wind_speed) == region)]
        X = _design(rows, scales)
        res = sm.Logit(rows.failed.to_numpy(float), sm.add_constant(X.to_numpy(), has_constant="add")).fit(
            disp=0, cov_type="cluster", cov_kwds={"groups": rows.plant_id.to_numpy()})
        got = got.set_index("term")
        np.testing.assert_allclose(got.loc[["intercept", *X.columns], "estimate"], res.params, rtol=1e-5)
        np.testing.assert_allclose(got.loc[["intercept", *X.columns], "p"], res.pvalues, rtol=1e-4)
    # no fit where either outcome has fewer than 10 runs
    for r in eff[eff.outcome == "failure"].drop_duplicates(["controller", "region"]).itertuples():
        if min(r.failed, r.runs - r.failed) < 10:
            assert r.status.startswith("too few"), (r.controller, r.region)


@_mu_stored
def test_model_uncertainty_equivalence_follows_from_the_runs():
    runs = _mu_runs()
    eq = pd.read_csv(MU / "equivalence.csv")
    meta = json.loads((MU / "meta.json").read_text())
    pert = runs[runs.plant == "perturbed"].set_index(["controller", "sample"]).sort_index()
    nom = runs[runs.plant == "nominal"].set_index(["controller", "sample"]).sort_index().reindex(pert.index)
    full = _region(pert.wind_speed) == FULL
    for _, r in eq.iterrows():
        sel = full & (pert.index.get_level_values(0) == r.controller)
        a, b = pert.failed.to_numpy(bool)[sel], nom.failed.to_numpy(bool)[sel]
        assert r["failure difference"] == pytest.approx(a.mean() - b.mean(), abs=1e-12)
        both = ~a & ~b
        e_p = pert.gen_speed_rms_error.to_numpy(float)[sel][both]
        e_n = nom.gen_speed_rms_error.to_numpy(float)[sel][both]
        assert r["valid pairs"] == int(both.sum())
        assert r["rms difference"] == pytest.approx(np.mean(e_p - e_n), rel=1e-6, abs=1e-9)
        assert r["rms margin"] == pytest.approx(meta["rms_margin"] * e_n.mean(), rel=1e-6)
        # the TOST read from the stored intervals and the margins
        inside = lambda lo, hi, m: -m < lo and hi < m  # noqa: E731
        f_eq = inside(r["failure diff low"], r["failure diff high"], meta["failure_margin"])
        r_eq = inside(r["rms diff low"], r["rms diff high"], r["rms margin"])
        assert (r["failure test"] == "equivalent") == f_eq and (r["rms test"] == "equivalent") == r_eq
        assert (r.robust == "holds") == (f_eq and r_eq)
        assert r["failure diff low"] <= r["failure difference"] <= r["failure diff high"]
        assert r["rms diff low"] <= r["rms difference"] <= r["rms diff high"]


# --------------------------------------------------------------------------------------------
# The paper reproduction: identical settings, the criteria inside the fault windows, the bound
# --------------------------------------------------------------------------------------------
_pr_stored = pytest.mark.skipif(not (PR / "window_ratios.csv").exists(), reason="no stored in-window criteria")


@_pr_stored
def test_paper_reproduction_identical_settings_recomputed():
    runs = pd.read_parquet(PR / "runs.parquet")
    stored = pd.read_csv(PR / "identical_settings.csv")
    figs = [c for c in runs.columns if c not in ("setting", "controller", "scenario", "seed", "wind_id", "flag")]
    found = set()
    settings = list(dict.fromkeys(runs.setting))
    for ctrl, g in runs.groupby("controller"):
        for i, a in enumerate(settings):
            for b in settings[i + 1:]:
                x = g[g.setting == a].sort_values(["scenario", "seed"])[figs].to_numpy(float)
                y = g[g.setting == b].sort_values(["scenario", "seed"])[figs].to_numpy(float)
                if x.shape == y.shape and np.array_equal(x, y, equal_nan=True):
                    found.add((ctrl, a, b))
    listed = set()
    for r in stored.itertuples():
        grp = r.settings.split(" = ")
        listed |= {(r.controller, a, b) for i, a in enumerate(grp) for b in grp[i + 1:]}
    assert found == listed


@_pr_stored
def test_paper_reproduction_window_ratios_and_fault_verdict_recomputed():
    from scipy import stats

    runs = pd.read_parquet(PR / "runs.parquet")
    wr = pd.read_csv(PR / "window_ratios.csv")
    vd = pd.read_csv(PR / "verdicts.csv", keep_default_na=False).set_index("claim")
    ident = pd.read_csv(PR / "identical_settings.csv")
    for _, r in wr.iterrows():
        setting = r.setting.split(" = ")[0]  # a merged row: the runs of its first setting
        g = runs[(runs.setting == setting) & (runs.controller == r.controller)]
        col = f"C1 [{r['from (s)']:g}-{r['to (s)']:g} s]"
        f = g[g.scenario == r.scenario].set_index("seed")[col]
        n = g[g.scenario == "normal"].set_index("seed")[col].reindex(f.index)
        ratio = (f / n).to_numpy(float)
        ratio = ratio[np.isfinite(ratio)]
        assert r["C1 ratio"] == pytest.approx(ratio.mean(), rel=1e-6)
        half = stats.t.ppf(0.975, ratio.size - 1) * ratio.std(ddof=1) / np.sqrt(ratio.size)
        assert (r["C1 low"], r["C1 high"]) == pytest.approx((ratio.mean() - half, ratio.mean() + half), rel=1e-6)
    # each controller's identical settings appear once
    for c in ident.itertuples():
        assert not wr[(wr.controller == c.controller)].setting.isin(c.settings.split(" = ")).any()
    # the verdict from the in-window ratios of the paper's plant: C1 and the speed RMS error below 1.25
    paper = wr[(wr.controller == "Adaptive PID") & wr.setting.str.split(" = ").apply(
        lambda s: "as published, constant power" in s)]
    ok = bool(((paper["C1 high"] <= 1.25) & (paper["gen speed RMS error (rad/s) high"] <= 1.25)
               & (paper.flagged == 0)).all())
    verdict = vd.loc["robust against pitch actuator faults", "verdict"]
    if paper.empty:  # runs stored before the in-window criteria
        assert verdict.startswith("not testable here")
    else:
        assert verdict == ("holds" if ok else "does not hold")


@_pr_stored
def test_paper_reproduction_bound_tightness_recomputed():
    runs = pd.read_parquet(PR / "runs.parquet")
    vd = pd.read_csv(PR / "verdicts.csv", keep_default_na=False).set_index("claim")
    a = runs[(runs.controller == "Adaptive PID") & ~runs.flagged.astype(bool)]
    ratio = (a["|Z| ultimate"] / a["|Z| bound sqrt(2c2/c1)"]).to_numpy(float)
    m = vd.loc["the filter Z is uniformly ultimately bounded within sqrt(2 c2/c1) (Theorem 1)"]
    assert m.verdict == ("holds" if (ratio <= 1).all() else "does not hold")
    assert f"at most {ratio.max():.2g}" in m.measure
