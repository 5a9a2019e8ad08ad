"""The analysis functions of the robustness studies on tiny synthetic tables (no study is rerun), and
the Cp scale of the plant (``TurbineParams.cp_scale``)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jaxwind as jw
from jaxwind.aerodynamics import actuator_disk_ct, aero_loads, cp_formula, power_coefficient
from jaxwind.plant import loads

STUDIES = Path(__file__).resolve().parent.parent / "studies"


def _study(name):
    if str(STUDIES) not in sys.path:
        sys.path.insert(0, str(STUDIES))
    spec = importlib.util.spec_from_file_location(f"_test_study_{name}", STUDIES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _wilson(k, n, z=1.959963984540054):
    """The Wilson score interval written out (the reference for the studies' shares)."""
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(c - h, 0.0) if k else 0.0, min(c + h, 1.0) if k < n else 1.0


# --------------------------------------------------------------------------------------------
# The Cp scale
# --------------------------------------------------------------------------------------------
def test_cp_scale_scales_the_aerodynamic_torque_exactly():
    p = jw.default_params()
    q = jw.replace_params(p, {"cp_scale": 0.87})
    st = jw.trim_rated(p, np.array([14.0, 18.0, 23.0])).state
    winds = jnp.asarray([14.3, 17.2, 24.0])
    a = loads(st, winds, p)
    b = loads(st, winds, q)
    np.testing.assert_allclose(np.asarray(b.torque), 0.87 * np.asarray(a.torque), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(b.cp), 0.87 * np.asarray(a.cp), rtol=1e-13)
    # the thrust is the actuator disk's of the scaled Cp
    np.testing.assert_allclose(np.asarray(b.thrust) / np.asarray(a.thrust),
                               np.asarray(actuator_disk_ct(0.87 * a.cp) / actuator_disk_ct(a.cp)), rtol=1e-12)
    # independent of the engine: the formula written out
    lam = 57.5 * 1.6 / 18.0
    ta = 0.5 * 1.225 * math.pi * 57.5**3 * 18.0**2 * 1.1 * float(cp_formula(lam, 12.0, np)) / lam
    got = aero_loads(p.rotor, 57.5, 1.225, np.array([18.0]), 0.0, np.array([1.6]), np.array([12.0]), xp=np,
                     cp_scale=1.1).torque[0]
    assert got == pytest.approx(ta, rel=1e-13)


def test_cp_scale_moves_the_trim_and_is_validated():
    p = jw.default_params()
    q = jw.replace_params(p, {"cp_scale": 0.9})
    # less power from the wind: rated is reached later and full load needs less pitch
    assert jw.rated_wind_speed(q) > jw.rated_wind_speed(p) + 0.3
    assert float(jw.trim_rated(q, [18.0]).pitch_deg[0]) < float(jw.trim_rated(p, [18.0]).pitch_deg[0]) - 1.0
    with pytest.raises(ValueError, match="cp_scale"):
        jw.parameters.validate_params(jw.replace_params(p, {"cp_scale": -1.0}))
    assert jw.parameters.PARAM_UNITS["cp_scale"] == "-"


# --------------------------------------------------------------------------------------------
# The unknown control direction
# --------------------------------------------------------------------------------------------
def test_control_direction_share_regulated_with_wilson_interval():
    cd = _study("control_direction")
    runs = pd.DataFrame({
        "controller": ["a"] * 4 + ["b"] * 2, "direction": ["reversed"] * 6, "rate_max_deg_s": [8.0] * 6,
        "flagged": [False, True, False, False, False, False],
        "max_overspeed": [0.05, np.nan, 0.12, 0.0, -0.05, 0.10],
        "min_speed_ratio": [0.95, np.nan, 0.95, 0.85, 0.91, 0.90],
        "nussbaum_gain_final": [-1.0, 5.0, 2.0, -3.0, 1.0, 1.0]})
    # run 0 inside the band; 1 flagged; 2 over-speed; 3 under-speed; b: both inside (edges included)
    np.testing.assert_array_equal(cd.regulated(runs), [True, False, False, False, True, True])
    sh = cd.share_table(runs).set_index("controller")
    assert sh.loc["a", "regulated"] == 1 and sh.loc["a", "runs"] == 4 and sh.loc["a", "share"] == 0.25
    assert (sh.loc["a", "ci_low"], sh.loc["a", "ci_high"]) == pytest.approx(_wilson(1, 4), abs=1e-12)
    assert (sh.loc["b", "ci_low"], sh.loc["b", "ci_high"]) == pytest.approx(_wilson(2, 2), abs=1e-12)
    assert sh.loc["a", "flagged"] == 1 and sh.loc["a", "N(xi) < 0 at the end"] == 2
    assert sh.loc["a", "under-speed (not flagged)"] == 1 and sh.loc["b", "under-speed (not flagged)"] == 0


def test_control_direction_mirrored_rotor_reverses_the_sensitivity():
    cd = _study("control_direction")
    p = jw.default_params()
    b0 = float(jw.trim_rated(p, [18.0]).pitch_deg[0])
    rev = cd.table_params(p, b0, True).rotor
    same = cd.table_params(p, b0, False).rotor
    lam = rev.tsr[35]  # 5.5, near the full-load trims' tip-speed ratios
    for beta in (12.0, 16.0, 20.0):  # grid points of the table (pitch step 0.2 deg)
        j = int(np.argmin(np.abs(rev.pitch_deg - beta)))
        bj = rev.pitch_deg[j]
        assert float(power_coefficient(rev, lam, bj, np)) == pytest.approx(float(cp_formula(lam, 2 * b0 - bj, np)), rel=1e-12)
        assert float(power_coefficient(same, lam, bj, np)) == pytest.approx(float(cp_formula(lam, bj, np)), rel=1e-12)
    # dCp/dbeta > 0 on the mirrored rotor around the mirrored trims, < 0 on the rotor as designed
    for beta in (10.0, 15.0, 20.0):
        d_rev = power_coefficient(rev, lam, beta + 0.5, np) - power_coefficient(rev, lam, beta - 0.5, np)
        d_same = power_coefficient(same, lam, beta + 0.5, np) - power_coefficient(same, lam, beta - 0.5, np)
        assert d_rev > 0 > d_same


# --------------------------------------------------------------------------------------------
# Model uncertainty
# --------------------------------------------------------------------------------------------
def _mu_table():
    """10 samples x 1 controller x 2 plants; the Cp scale 0.86..1.14 and winds in both regions; the
    endpoint's columns from ``analysis.failure_endpoint``."""
    from jaxwind import analysis

    n = 10
    scale = np.linspace(0.86, 1.14, n)
    base = {"controller": "c", "sample": np.arange(n), "plant_id": np.arange(n),
            "wind_speed": np.r_[np.full(4, 13.0), np.full(6, 20.0)], "turbine.cp_scale": scale,
            **{col: np.full(n, nom) for col, (_, _, nom) in _study("model_uncertainty").PARAMETERS.items()
               if col != "turbine.cp_scale"}}
    never = np.full(n, np.nan)
    pert = pd.DataFrame({**base, "plant": "perturbed",
                         # fails: sample 0 flagged, sample 1 over-speed 12 %, sample 9 flagged
                         "flagged": [True, False, False, False, False, False, False, False, False, True],
                         "flag_time_s": [300.0] + [np.nan] * 8 + [700.0],
                         "overspeed_time_s": [np.nan, 450.0] + [np.nan] * 8,
                         # sample 2 is held below 90 % near rated: not a failure there (full load only)
                         "low_speed_time_s": [np.nan, np.nan, 500.0] + [np.nan] * 7,
                         "max_overspeed": [np.nan, 0.12, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, np.nan],
                         "gen_speed_rms_error": [np.nan, 2.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.7, np.nan],
                         "C2": np.full(n, 1e-4), "pitch_travel_deg": np.full(n, 100.0)})
    nom = pd.DataFrame({**base, "turbine.cp_scale": 1.0, "plant": "nominal",
                        "flagged": [True] + [False] * 9,  # sample 0 fails on the nominal plant too
                        "flag_time_s": [250.0] + [np.nan] * 9, "overspeed_time_s": never, "low_speed_time_s": never,
                        "max_overspeed": [np.nan] + [0.03] * 9,
                        "gen_speed_rms_error": [np.nan] + [0.5] * 9,
                        "C2": np.full(n, 1e-4), "pitch_travel_deg": np.full(n, 100.0)})
    return analysis.failure_endpoint(pd.concat([pert, nom], ignore_index=True), duration_s=1400.0)


NEAR, FULL = "near rated (11-15 m/s)", "full load (>= 15 m/s)"


def test_model_uncertainty_failures_by_region_are_paired():
    mu = _study("model_uncertainty")
    df = _mu_table()
    np.testing.assert_array_equal(df.failed[:10], [1, 1, 0, 0, 0, 0, 0, 0, 0, 1])
    assert mu.REGIONS[0][0] == NEAR and mu.FULL == FULL
    reg = mu.failure_by_region(df).set_index("region")
    r = reg.loc["all"]
    assert (r.failed, r.runs, r["failed nominal"]) == (3, 10, 1)
    assert (r.ci_low, r.ci_high) == pytest.approx(_wilson(3, 10), abs=1e-12)
    assert r.difference == pytest.approx(0.2)  # samples 1 and 9 fail only when perturbed
    # the exact McNemar test of 2 discordant pairs, both one way: p = 2 * 0.5**2
    assert (r["perturbed only"], r["nominal only"]) == (2, 0) and r.p_exact == pytest.approx(0.5)
    near = reg.loc[NEAR]
    assert (near.failed, near.runs, near["failed nominal"]) == (2, 4, 1)
    assert near.difference == pytest.approx(0.25) and near.p_exact == pytest.approx(1.0)
    full = reg.loc[FULL]
    assert (full.failed, full.runs) == (1, 6)
    assert full.diff_low_cluster <= full.difference <= full.diff_high_cluster


def test_model_uncertainty_binned_by_parameter():
    mu = _study("model_uncertainty")
    b = mu.binned(_mu_table(), n_bins=5)
    cp = b[b.parameter == "turbine.cp_scale"].sort_values("bin")
    assert cp.runs.tolist() == [2] * 5
    assert cp.failed.tolist() == [2, 0, 0, 0, 1]
    assert cp.rate.tolist() == [1.0, 0.0, 0.0, 0.0, 0.5]
    # speed error of the valid runs per fifth, and its paired change against the nominal twin
    assert cp.gen_speed_rms_error.tolist()[1:] == pytest.approx([1.0, 0.5, 0.5, 0.7])
    assert cp.gen_speed_rms_error_diff.tolist()[1:] == pytest.approx([0.5, 0.0, 0.0, 0.2])
    assert cp.pairs.tolist() == [0, 2, 2, 2, 1]
    assert np.isnan(cp.gen_speed_rms_error.iloc[0])  # no valid run in the first fifth


def _synthetic_plants(n_plants, winds, seed):
    """A perturbed-only table: ``n_plants`` plants over the study file's ranges, ``winds`` runs each
    (mean wind 15-25 m/s: full load; turbulence A-C), with ``plant_id``; the predictors' z-scores."""
    mu = _study("model_uncertainty")
    rng = np.random.default_rng(seed)
    lo_hi = {"turbine.drivetrain.rotor_inertia": (3.85e7, 7.15e7), "turbine.drivetrain.gen_inertia": (234, 546),
             "turbine.drivetrain.shaft_stiffness": (9e8, 5.4e9), "turbine.drivetrain.shaft_damping": (200, 2e6),
             "turbine.pitch.wn_nominal": (7.78, 14.44), "turbine.cp_scale": (0.85, 1.15)}
    plants = {}
    for col, (lo, hi) in lo_hi.items():
        u = rng.uniform(size=n_plants)
        plants[col] = lo * (hi / lo) ** u if col in mu.LOG_PARAMETERS else lo + (hi - lo) * u
    j = np.repeat(np.arange(n_plants), winds)
    df = pd.DataFrame({"controller": "c", "plant": "perturbed", "sample": np.arange(j.size), "plant_id": j,
                       "wind_speed": rng.uniform(15, 25, j.size), "turbulence": rng.choice(["A", "B", "C"], j.size),
                       **{c: v[j] for c, v in plants.items()}})
    sc = mu.scales(df)
    return mu, df, sc, mu.design(df, sc, turbulence=False)


def test_joint_regression_recovers_known_coefficients():
    mu, df, sc, X = _synthetic_plants(600, 5, seed=3)
    # the standardisation: log10 for stiffness and damping, unit variance
    assert sc.set_index("term").loc["log shaft damping", "transform"] == "log10"
    np.testing.assert_allclose(X.std(ddof=1).to_numpy(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(X.mean().to_numpy(), 0.0, atol=1e-12)
    rng = np.random.default_rng(4)
    truth = {"rotor inertia": 0.30, "log shaft damping": -0.20, "Cp scale": 0.10, "mean wind": 0.50}
    beta = np.array([truth.get(t, 0.0) for t in X.columns])
    plant_effect = rng.normal(0, 0.2, 600)[df.plant_id]
    y = 2.0 + X.to_numpy() @ beta + plant_effect + rng.normal(0, 0.2, len(df))
    (res, keep), status = mu.fit_regression(y, X, df.plant_id, "linear")
    assert status == "fit" and keep == list(range(8))
    est = dict(zip(["intercept", *X.columns], res.params))
    se = dict(zip(["intercept", *X.columns], res.bse))
    for term in X.columns:
        assert abs(est[term] - truth.get(term, 0.0)) < 4 * se[term], term
    assert est["intercept"] == pytest.approx(2.0, abs=4 * se["intercept"])
    # logistic: the failure's log-odds linear in the terms
    eta = -1.0 + X.to_numpy() @ (1.5 * beta) + rng.normal(0, 0.3, 600)[df.plant_id]
    fail = rng.uniform(size=len(df)) < 1 / (1 + np.exp(-eta))
    (res, _), status = mu.fit_regression(fail.astype(float), X, df.plant_id, "logistic")
    assert status == "fit"
    for term, b, s in zip(X.columns, res.params[1:], res.bse[1:]):
        assert abs(b - 1.5 * truth.get(term, 0.0)) < 4 * s, term
    assert res.params[list(X.columns).index("rotor inertia") + 1] > 0.2  # recovered, not just "not excluded"


def test_cluster_standard_errors_by_hand_and_widened_by_repeated_rows():
    mu, df, sc, X = _synthetic_plants(300, 1, seed=5)
    rng = np.random.default_rng(6)
    y = 1.0 + 0.4 * X["rotor inertia"].to_numpy() + rng.normal(0, 0.5, len(df))
    (one, _), _ = mu.fit_regression(y, X, df.plant_id, "linear")
    # every plant's row repeated 5 times: no new information; the clustered SE stays, a naive one shrinks
    rep = np.repeat(np.arange(len(df)), 5)
    Xr, yr, gr = X.iloc[rep].reset_index(drop=True), y[rep], df.plant_id.to_numpy()[rep]
    (five, _), _ = mu.fit_regression(yr, Xr, gr, "linear")
    import statsmodels.api as sm

    naive = sm.OLS(yr, sm.add_constant(Xr.to_numpy())).fit()
    np.testing.assert_allclose(five.params, one.params, rtol=1e-10)
    assert np.all(five.bse > 2.0 * naive.bse[: len(five.bse)])
    np.testing.assert_allclose(five.bse, one.bse, rtol=0.05)
    # the clustered covariance written out: (X'X)^-1 (sum_g X_g' u_g u_g' X_g) (X'X)^-1 with the
    # small-sample factor G/(G-1) (N-1)/(N-K)
    A = np.column_stack([np.ones(len(yr)), Xr.to_numpy()])
    u = yr - A @ five.params
    bread = np.linalg.inv(A.T @ A)
    meat = np.zeros((A.shape[1],) * 2)
    for g in np.unique(gr):
        s = A[gr == g].T @ u[gr == g]
        meat += np.outer(s, s)
    G, N, K = len(np.unique(gr)), len(yr), A.shape[1]
    V = bread @ meat @ bread * G / (G - 1) * (N - 1) / (N - K)
    np.testing.assert_allclose(five.bse, np.sqrt(np.diag(V)), rtol=1e-8)


def test_joint_regression_says_too_few_failures_and_separation():
    mu, df, sc, X = _synthetic_plants(100, 2, seed=7)
    few = np.zeros(len(df))
    few[:9] = 1
    fit, status = mu.fit_regression(few, X, df.plant_id, "logistic")
    assert fit is None and status.startswith("too few failures to fit")
    fit, status = mu.fit_regression(1 - few, X, df.plant_id, "logistic")
    assert fit is None and status.startswith("too few runs without failure")
    sep = (X["Cp scale"].to_numpy() > 0.3).astype(float)  # the Cp scale predicts the failure perfectly
    fit, status = mu.fit_regression(sep, X, df.plant_id, "logistic")
    assert fit is None and "separation" in status
    # effects() writes the reason in place of the coefficients
    d = df.assign(failed=few.astype(bool), gen_speed_rms_error=1.0, xi_drift_margin_s=np.inf)
    eff = mu.effects(d)
    f = eff[(eff.outcome == "failure") & (eff.region == "all")]
    assert len(f) == 1 and f.status.iloc[0].startswith("too few failures to fit") and np.isnan(f.estimate.iloc[0])
    assert (eff[eff.outcome == "RMS speed error"].status == "fit").all()


def _pairs_table(n_plants, winds, fail_p, fail_n, rms_p, rms_n):
    """Perturbed and nominal twins in full load (20 m/s) with the given failures and RMS errors."""
    n = n_plants * winds
    base = {"controller": "c", "sample": np.arange(n), "plant_id": np.arange(n) // winds, "wind_speed": 20.0}
    pert = pd.DataFrame({**base, "plant": "perturbed", "failed": fail_p, "gen_speed_rms_error": rms_p})
    nom = pd.DataFrame({**base, "plant": "nominal", "failed": fail_n, "gen_speed_rms_error": rms_n})
    return pd.concat([pert, nom], ignore_index=True)


def test_tost_rule_inside_outside_and_across_the_margin():
    mu = _study("model_uncertainty")
    assert mu.tost(-0.02, 0.03, 0.05) == "equivalent"
    assert mu.tost(-0.02, 0.06, 0.05) == "inconclusive"
    assert mu.tost(-0.06, 0.01, 0.05) == "inconclusive"
    assert mu.tost(0.05, 0.09, 0.05) == "beyond the margin"
    assert mu.tost(-0.2, -0.06, 0.05) == "beyond the margin"
    assert mu.tost(np.nan, 0.01, 0.05) == "inconclusive"
    rng = np.random.default_rng(8)
    n = 1000
    nominal_rms = rng.uniform(0.8, 1.2, n)
    no_fail = np.zeros(n, bool)
    # the same plant: equivalent, robust; no discordant pair: +/- the exact upper limit of the discordant share
    eq = mu.equivalence(_pairs_table(200, 5, no_fail, no_fail, nominal_rms + rng.normal(0, 0.01, n), nominal_rms))
    r = eq.iloc[0]
    assert (r["failure test"], r["rms test"], r.robust) == ("equivalent", "equivalent", "holds")
    assert r["failure diff high"] == pytest.approx(1 - 0.1 ** (1 / n)) and r["failure diff low"] == -r["failure diff high"]
    assert r["rms margin"] == pytest.approx(0.1 * nominal_rms.mean())
    # 20 % more failures on the perturbed plants (all one way): beyond the +/- 5 point margin
    more = np.zeros(n, bool)
    more[rng.choice(n, 200, replace=False)] = True
    r = mu.equivalence(_pairs_table(200, 5, more, no_fail, nominal_rms, nominal_rms)).iloc[0]
    assert r["failure test"] == "beyond the margin" and r.robust == "does not hold"
    assert r["failure difference"] == pytest.approx(0.2) and r["valid pairs"] == 800
    # a 25 % higher RMS error: beyond +/- 10 %
    r = mu.equivalence(_pairs_table(200, 5, no_fail, no_fail, 1.25 * nominal_rms, nominal_rms)).iloc[0]
    assert r["rms test"] == "beyond the margin" and r.robust == "does not hold"
    # 3 % more failures from 40 pairs: the interval crosses the margin: not shown either way
    few = np.zeros(40, bool)
    few[:2] = True
    r = mu.equivalence(_pairs_table(20, 2, few, np.zeros(40, bool), nominal_rms[:40], nominal_rms[:40])).iloc[0]
    assert r["failure test"] == "inconclusive" and r.robust == "not shown"


# --------------------------------------------------------------------------------------------
# The paper reproduction's rankings
# --------------------------------------------------------------------------------------------
def test_rank_cell_lowest_only_where_the_interval_excludes_zero():
    pr = _study("paper_reproduction")
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 0.01, 10)
    lowest, tied, diffs = pr.rank_cell({"A": 1.0 + noise, "B": 2.0 + noise, "C": 3.0 + noise[::-1]})
    assert lowest == "A" and tied == ["A"]
    m, lo, hi = diffs[("A", "B")]
    assert m == pytest.approx(-1.0) and lo == pytest.approx(-1.0) and hi == pytest.approx(-1.0)
    # A and B differ by noise of both signs only: not distinguishable
    wobble = np.array([0.1, -0.1] * 5)
    lowest, tied, _ = pr.rank_cell({"A": 1.0 + noise, "B": 1.0 + noise + wobble, "C": 3.0 + noise})
    assert lowest is None and set(tied) == {"A", "B"}
    # a flagged run (NaN) counts as the worst valid value of the cell: it cannot make A lowest
    a = 0.5 + noise.copy()
    a[3] = np.nan
    filled = pr.worst_filled({"A": a, "B": 1.0 + noise})
    assert filled["A"][3] == pytest.approx(np.nanmax(np.r_[a, 1.0 + noise]))


def test_rankings_and_fault_ratios_on_a_synthetic_table():
    pr = _study("paper_reproduction")
    rows = []
    for seed in range(10):
        for scen in pr.SCENARIOS:
            for ctrl, level in (("IBC", 2.0), ("MFO-PID", 3.0), ("Adaptive PID", 1.0)):
                f = 1.5 if (ctrl == "IBC" and scen != "normal") else 1.0
                v = level * f * (1 + 0.01 * seed)
                rows.append({"setting": "s", "controller": ctrl, "scenario": scen, "seed": seed, "C1": v,
                             "C2 (rad/s)": v, "C3 (W)": -v if ctrl == "Adaptive PID" else v, "flagged": False})
    tab = pd.DataFrame(rows)
    tab.loc[(tab.controller == "Adaptive PID") & (tab.scenario == "normal") & (tab.seed == 0), "C2 (rad/s)"] = np.nan
    rk = pr.rankings(tab)
    assert len(rk) == 12 and rk["adaptive is lowest"].all()
    c2 = rk[(rk.criterion == "C2 (rad/s)") & (rk.scenario == "normal")].iloc[0]
    assert c2["flagged Adaptive PID"] == 1
    # the flagged run counts as the cell's worst (3.27: MFO-PID seed 9); the mean follows
    assert c2["mean Adaptive PID"] == pytest.approx((3.0 * 1.09 + sum(1 + 0.01 * s for s in range(1, 10))) / 10)
    fr = pr.fault_ratios(tab).set_index(["controller", "scenario"])
    assert fr.loc[("IBC", "dynamic change"), "ratio"] == pytest.approx(1.5)
    assert fr.loc[("Adaptive PID", "bias + PW"), "ratio"] == pytest.approx(1.0)
    assert fr.loc[("IBC", "bias + PW"), "ci_low"] == pytest.approx(1.5)


def test_model_uncertainty_sample_table_shares_plants_and_nominal_twins():
    from jaxwind import study as st

    mu = _study("model_uncertainty")
    study = st.load_study(mu.STUDY)
    table = mu.sample_table(study, n_plants=8)
    cols = [c for c in table.columns if c.startswith("turbine.")]
    assert sorted(cols) == sorted(mu.PARAMETERS)
    plants = table[cols].to_numpy()
    assert len(np.unique(plants, axis=0)) == 8
    np.testing.assert_array_equal(plants, plants[table["sample"].to_numpy() % 8])
    for col in cols:  # inside the study file's ranges
        lo, hi = study.turbine_inputs[col.removeprefix("turbine.")].args[:2]
        assert lo <= table[col].min() and table[col].max() <= hi
    nom = mu.nominal_table(table)
    for col, (_, _, value) in mu.PARAMETERS.items():
        assert (nom[col] == value).all()
        assert value == pytest.approx(float(jw.parameters._get(jw.default_params(), col.removeprefix("turbine."))))
    pd.testing.assert_frame_equal(nom.drop(columns=cols), table.drop(columns=cols))


# --------------------------------------------------------------------------------------------
# The paper reproduction: small-sample intervals, criteria inside the fault windows, identical settings
# --------------------------------------------------------------------------------------------
def test_seed_interval_is_student_t_for_ten_seeds():
    from scipy import stats

    pr = _study("paper_reproduction")
    v = np.array([1.0, 1.3, 0.8, 1.1, 0.9, 1.25, 1.05, 0.7, 1.4, 1.0])
    m, lo, hi = pr.seed_interval(v)
    half = stats.t.ppf(0.975, 9) * v.std(ddof=1) / math.sqrt(10)
    assert (m, lo, hi) == pytest.approx((v.mean(), v.mean() - half, v.mean() + half), rel=1e-12)
    # wider than the percentile bootstrap, which undercovers at n = 10
    _, blo, bhi = jw.analysis.bootstrap_mean(v, 4000, np.random.default_rng(0))
    assert hi - lo > bhi - blo
    # more values: the bootstrap
    w = np.tile(v, 3)
    assert pr.seed_interval(w, 4000, np.random.default_rng(0)) == pytest.approx(
        jw.analysis.bootstrap_mean(w, 4000, np.random.default_rng(0)))


def test_window_criteria_written_out():
    pr = _study("paper_reproduction")
    p = jw.default_params()
    P, W = p.generator.rated_power, p.generator.rated_gen_speed
    t = np.arange(1, 1301) * 1.0  # one sample a second for the test
    pg = np.full((2, t.size), P)
    pg[:, (t >= 400) & (t < 600)] = P * 1.1  # 10 % above rated inside the first window only
    pg[1, 500] = P * 1.5
    tr = np.zeros((2, t.size))
    tr[:, (t >= 700) & (t < 900)] = 0.02
    wg = np.full((2, t.size), W)
    wg[0, (t >= 1000) & (t < 1200)] = W + 3.0
    metrics = {"flagged": np.array([False, True]), "flag_time_s": np.array([np.nan, 950.0])}
    out = pr.window_criteria(t, {"gen_power": pg, "torsion_rate": tr, "gen_speed": wg}, metrics, p)
    c = lambda crit, a, b: out[pr.window_columns(crit, a, b)]  # noqa: E731
    assert c("C1", 400, 600)[0] == pytest.approx(0.1)
    assert c("C1", 400, 600)[1] == pytest.approx(0.1 + 0.4 / 200)
    assert c("C3 (W)", 400, 600)[1] == pytest.approx(0.5 * P)
    assert c("C1", 700, 900)[0] == pytest.approx(0.0, abs=1e-12)
    assert c("C2 (rad/s)", 700, 900) == pytest.approx([0.02, 0.02])
    assert c("gen speed RMS error (rad/s)", 1000, 1200)[0] == pytest.approx(3.0)
    # run 1 was flagged at 950 s: nothing from the window that ends after it
    assert np.isnan(c("C1", 1000, 1200)[1]) and np.isfinite(c("C1", 700, 900)[1])


def test_window_criteria_over_the_whole_run_match_the_engine():
    """The in-window criteria over [0, T) are the engine's whole-run C1-C3 and speed RMS error."""
    pr = _study("paper_reproduction")
    cfg = jw.SimConfig(duration_s=30.0, record_every_s=0.01, noise=True,
                       channels=("gen_speed", "gen_power", "torsion_rate"))
    r = jw.simulate(jw.IBC(), jw.mfo.study_wind(), faults=jw.stack_faults([jw.paper_faults("none")] * 2),
                    config=cfg, turbine_ids=np.array([2, 6]))
    out = pr.window_criteria(r.time_s, r.channels, r.metrics, jw.default_params(), windows=((0.0, 30.0 + 1e-9),))
    for crit, key in (("C1", "C1"), ("C2 (rad/s)", "C2"), ("C3 (W)", "C3"), ("gen speed RMS error (rad/s)",
                                                                         "gen_speed_rms_error")):
        np.testing.assert_allclose(out[pr.window_columns(crit, 0.0, 30.0 + 1e-9)], r.metrics[key], rtol=2e-4)


def _paper_table(window_factor=1.0, whole_factor=1.0, same_torque=True):
    """Three controllers, 10 seeds, the four scenarios in two settings; the adaptive PID's in-window
    criteria under a fault ``window_factor`` times the normal case's; with ``same_torque`` the MFO-PID's
    and the adaptive PID's runs identical in both settings (the IBC's differ)."""
    pr = _study("paper_reproduction")
    rows = []
    settings = (pr.PAPER_SETTING, "baseline, constant power")
    for si, setting in enumerate(settings):
        for seed in range(10):
            for scen in pr.SCENARIOS:
                for ctrl, level in (("IBC", 2.0), ("MFO-PID", 3.0), ("Adaptive PID", 1.0)):
                    bump = 1 + 0.01 * seed + (0.1 * si if (ctrl == "IBC" or not same_torque) else 0.0)
                    fault = scen != "normal" and ctrl == "Adaptive PID"
                    v = level * bump * (whole_factor if fault else 1.0)
                    row = {"setting": setting, "controller": ctrl, "scenario": scen, "seed": seed, "wind_id": seed,
                           "C1": v, "C2 (rad/s)": v, "C3 (W)": v, "flagged": False, "flag": "",
                           "p99 step (deg)": level, "max step (deg)": level}
                    for a, b in pr.FAULT_WINDOWS:
                        for crit in pr.WINDOW_CRITERIA:
                            row[pr.window_columns(crit, a, b)] = level * bump * (window_factor if fault else 1.0)
                    if ctrl == "Adaptive PID":
                        row.update({"|Z| ultimate": 1e-4 * (1 + seed), "|Z| bound sqrt(2c2/c1)": 1.0, "xi - xi0": 0.1,
                                    "drift margin (h)": 1.5 + seed})
                    rows.append(row)
    return pr, pd.DataFrame(rows)


def test_identical_settings_are_detected_and_counted_once():
    pr, tab = _paper_table()
    same = pr.identical_settings(tab)
    grp = [pr.PAPER_SETTING, "baseline, constant power"]
    assert same == {"MFO-PID": [grp], "Adaptive PID": [grp]}  # the IBC's runs differ
    m = pr.merge_identical(tab)
    assert len(m) == len(tab) - 2 * 40  # the MFO-PID's and the adaptive PID's second setting dropped
    assert set(m[m.controller == "Adaptive PID"].setting) == {pr.merged_label(grp)}
    assert set(m[m.controller == "IBC"].setting) == set(grp)
    bs = pr.bound_share(tab)
    assert len(bs) == 1 and bs["valid runs"].iloc[0] == 40  # not 80
    assert bs["max ratio"].iloc[0] == pytest.approx(1e-3) and bs["median ratio"].iloc[0] == pytest.approx(5.5e-4)
    # one differing value breaks the identity
    tab2 = tab.copy()
    i = tab2.index[(tab2.controller == "MFO-PID") & (tab2.setting == grp[1])][3]
    tab2.loc[i, "C2 (rad/s)"] *= 1.0 + 1e-6
    assert pr.identical_settings(tab2) == {"Adaptive PID": [grp]}
    _, diff = _paper_table(same_torque=False)
    assert pr.identical_settings(diff) == {}


def test_fault_verdict_rests_on_the_windows(tmp_path):
    # the whole run hardly moves (x1.02), the windows by x1.6: the faults matter
    pr, tab = _paper_table(window_factor=1.6, whole_factor=1.02)
    wr = pr.window_ratios(tab)
    a = wr[wr.controller == "Adaptive PID"]
    # the identical settings counted once: the five windows of the three faulty scenarios
    assert len(a) == 5 and set(a.setting) == {pr.merged_label([pr.PAPER_SETTING, "baseline, constant power"])}
    assert a["C1 ratio"].to_numpy() == pytest.approx(1.6)
    assert set(a.window) == {"PW", "HL", "HAC", "bias + PW", "eff. + HL"}
    assert wr[wr.controller == "IBC"]["C1 ratio"].to_numpy() == pytest.approx(1.0)
    vd = pr.verdicts(tab, tmp_path).set_index("claim")
    faults = vd.loc["robust against pitch actuator faults"]
    assert faults.verdict == "does not hold" and "x1.6" in faults.measure
    # the whole-run ratio alone (the earlier rule) would have passed
    fr = pr.fault_ratios(tab)
    assert (fr[fr.controller == "Adaptive PID"].ci_high < pr.FAULT_RATIO_LIMIT).all()
    _, ok = _paper_table(window_factor=1.05, whole_factor=1.02)
    assert pr.verdicts(ok, tmp_path).set_index("claim").loc["robust against pitch actuator faults", "verdict"] == "holds"
    # Theorem 1: holds, with its tightness beside
    uub = vd.loc["the filter Z is uniformly ultimately bounded within sqrt(2 c2/c1) (Theorem 1)"]
    assert uub.verdict == "holds" and "at most 0.001" in uub.measure and "1e+03 times" in uub.measure
    # the drift counted once over identical settings
    assert "xi grew in 40 of 40" in vd.loc["all internal signals are bounded", "measure"]
