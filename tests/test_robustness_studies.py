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
    """10 samples x 1 controller x 2 plants; the Cp scale 0.86..1.14 and winds in both regions."""
    n = 10
    scale = np.linspace(0.86, 1.14, n)
    base = {"controller": "c", "sample": np.arange(n), "wind_speed": np.r_[np.full(4, 13.0), np.full(6, 20.0)],
            "turbine.cp_scale": scale,
            **{col: np.full(n, nom) for col, (_, _, nom) in _study("model_uncertainty").PARAMETERS.items()
               if col != "turbine.cp_scale"}}
    pert = pd.DataFrame({**base, "plant": "perturbed",
                         # fails: sample 0 flagged, sample 1 over-speed 12 %, sample 9 flagged
                         "flagged": [True, False, False, False, False, False, False, False, False, True],
                         "max_overspeed": [np.nan, 0.12, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, np.nan],
                         "gen_speed_rms_error": [np.nan, 2.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.7, np.nan],
                         "C2": np.full(n, 1e-4), "pitch_travel_deg": np.full(n, 100.0)})
    nom = pd.DataFrame({**base, "turbine.cp_scale": 1.0, "plant": "nominal",
                        "flagged": [True] + [False] * 9,  # sample 0 fails on the nominal plant too
                        "max_overspeed": [np.nan] + [0.03] * 9,
                        "gen_speed_rms_error": [np.nan] + [0.5] * 9,
                        "C2": np.full(n, 1e-4), "pitch_travel_deg": np.full(n, 100.0)})
    return pd.concat([pert, nom], ignore_index=True)


def test_model_uncertainty_failures_by_region_are_paired():
    mu = _study("model_uncertainty")
    df = _mu_table()
    np.testing.assert_array_equal(mu.failed(df)[:10], [1, 1, 0, 0, 0, 0, 0, 0, 0, 1])
    reg = mu.failure_by_region(df).set_index("region")
    r = reg.loc["all"]
    assert (r.failed, r.runs, r["failed nominal"]) == (3, 10, 1)
    assert (r.ci_low, r.ci_high) == pytest.approx(_wilson(3, 10), abs=1e-12)
    assert r.difference == pytest.approx(0.2)  # samples 1 and 9 fail only when perturbed
    near = reg.loc["near rated (12-15 m/s)"]
    assert (near.failed, near.runs, near["failed nominal"]) == (2, 4, 1)
    assert near.difference == pytest.approx(0.25)
    full = reg.loc["full load (15-25 m/s)"]
    assert (full.failed, full.runs) == (1, 6)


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
