"""Robustness to model uncertainty: every controller on plants that differ from the one it was designed on.

    python studies/model_uncertainty.py --out runs/model_uncertainty     # runs (or resumes) both studies
    python studies/model_uncertainty.py --out runs/model_uncertainty --tables-only

``studies/model_uncertainty.toml``: the IBC, the MFO-PID, the adaptive PID in its paper form and in its
variant ``antiwindup+xi-deadzone``, and the user-written gain-scheduled PI of ``examples/gain_scheduled_pi/``
(through ``plugins``), on turbines whose rotor and generator inertias, shaft stiffness and damping, pitch
actuator natural frequency and Cp scale (``TurbineParams.cp_scale``) are drawn per turbine over the
ranges the study file states and explains; mean winds from 12 to 25 m/s (near rated and full load,
where the pitch loop acts), IEC class A-C rotor-effective turbulence, no actuator fault, 1,400 s (the
time scale of the adaptive law's drift), criteria from 100 s, float32, criteria only; ``N_PLANTS``
(200) plants drawn by a Latin hypercube over the six parameters, each met by ``samples/N_PLANTS`` (5)
winds of the study's own Latin hypercube (``sample_table``; ``plant_id`` = sample mod ``N_PLANTS``).

The study file runs twice on one sample table (the same winds and sensor noise, ``wind_seed`` = sample):
as drawn ("perturbed") and with every turbine parameter at its nominal value ("nominal"), so each
perturbed run has a nominal twin and the effect of the plant is a paired difference. A run **failed**
by the one failure endpoint of ``jaxwind.analysis.failure_endpoint``: a flag, a generator over-speed
above 10 % of rated (``thresholds.max_overspeed``), or, in full load, the speed held below 90 % of
rated for more than 60 s; its time and cause are stored per run.

The analysis:

- ``failure_by_region``: failures on the perturbed and the nominal plants (Wilson intervals) and their
  paired difference with the exact McNemar test (``analysis.paired_failure_test``) and a bootstrap
  clustered by plant (``analysis.cluster_bootstrap_mean``);
- ``effects``: the effect of each parameter from one joint regression per controller and region: the
  six parameters standardised (the shaft's stiffness and damping by their log) and the mean wind, with
  the turbulence class as an adjustment; logistic for the failure, linear for the RMS speed error of
  the valid runs and for the log10 drift margin of the adaptive arms; standard errors clustered by
  plant (statsmodels); "too few failures to fit" where either outcome has fewer than ``MIN_EVENTS``
  runs or the fit separates;
- ``equivalence``: in full load, two one-sided tests (TOST) of the paired perturbed - nominal
  differences against stated margins: the failure rate's 90 % interval inside +/- ``FAILURE_MARGIN``
  and the RMS speed error's (valid pairs) inside +/- ``RMS_MARGIN`` of the nominal mean; "robust to model
  uncertainty" per controller follows from it;
- ``binned``: the one-at-a-time fifths of each parameter, kept as a descriptive figure only (six
  parameters vary together, so a fifth's contrast is confounded with the others).

Writes into ``--tables`` (default ``studies/results/model_uncertainty``): ``runs.parquet`` (one row per
run, both plants: every input and figure, the drift margin, the endpoint's columns), ``failure_by_region.csv``,
``effects.csv``, ``equivalence.csv``, ``scales.csv`` (the predictors' standardisation), ``binned.csv``,
``fig_failure_vs_parameters.png``, ``fig_speed_error_vs_parameters.png``, ``fig_c2_vs_parameters.png``,
``summary.md``, ``meta.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from jaxwind import analysis
from jaxwind.analysis import bootstrap_mean, wilson_interval

from _common import markdown_table, write_runs

HERE = Path(__file__).resolve().parent
STUDY = HERE / "model_uncertainty.toml"
RESULTS = HERE / "results" / "model_uncertainty"
#: the randomised parameters: column -> (short name, unit, the benchmark's value)
PARAMETERS = {
    "turbine.drivetrain.rotor_inertia": ("rotor inertia", "kg m^2", 55e6),
    "turbine.drivetrain.gen_inertia": ("generator inertia", "kg m^2", 390.0),
    "turbine.drivetrain.shaft_stiffness": ("shaft stiffness", "N m/rad", 2.7e9),
    "turbine.drivetrain.shaft_damping": ("shaft damping", "N m s/rad", 775.49),
    "turbine.pitch.wn_nominal": ("actuator natural frequency", "rad/s", 11.11),
    "turbine.cp_scale": ("Cp scale", "-", 1.0),
}
LOG_PARAMETERS = ("turbine.drivetrain.shaft_stiffness", "turbine.drivetrain.shaft_damping")
#: the operating regions of ``jaxwind.analysis`` that the study's winds (12-25 m/s) fall in
REGIONS = tuple((label, lo, hi) for label, lo, hi in analysis.OPERATING_REGIONS if hi > 12.0)
FULL = analysis.FULL_LOAD_REGION
FIGURES = ("C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "min_speed_ratio", "pitch_travel_deg",
           "max_pitch_rate_deg_s", "time_at_rate_limit_s", "flagged", "flag_code", "flag_time_s",
           "overspeed_time_s", "low_speed_time_s", "xi_drift_final", "xi_drift_margin_s")
ENDPOINT = ("failed", "failure_time_s", "failure_cause", "observed_s")
#: the adaptive arms (a drifting xi: a drift margin to regress)
ADAPTIVE = ("adaptive-pid", "adaptive-pid-antiwindup+xi-deadzone")
N_BINS = 5
N_PLANTS = 200  # distinct plants; the samples share them in turn (``sample_table``)
N_BOOT = 2000
#: the regression's predictors: term -> (parameter column or "wind_speed", transform); standardised
TERMS = {
    "rotor inertia": ("turbine.drivetrain.rotor_inertia", "linear"),
    "generator inertia": ("turbine.drivetrain.gen_inertia", "linear"),
    "log shaft stiffness": ("turbine.drivetrain.shaft_stiffness", "log"),
    "log shaft damping": ("turbine.drivetrain.shaft_damping", "log"),
    "actuator natural frequency": ("turbine.pitch.wn_nominal", "linear"),
    "Cp scale": ("turbine.cp_scale", "linear"),
    "mean wind": ("wind_speed", "linear"),
}
#: a logistic fit needs at least this many runs of either outcome [choice]
MIN_EVENTS = 10
#: the equivalence margins of "robust to model uncertainty" in full load [choice]: the paired failure-rate
#: difference within +/- 5 points, the RMS speed error's within +/- 10 % of the nominal mean; 90 % intervals
#: (two one-sided tests at 5 % each)
FAILURE_MARGIN = 0.05
RMS_MARGIN = 0.10
EQ_CONFIDENCE = 0.90


def region_of(wind_speed):
    """The operating region's label of each mean wind (``REGIONS``, those of ``jaxwind.analysis``)."""
    return analysis.operating_region(wind_speed, REGIONS)


def sample_table(study, n_plants=None):
    """The study's sample table (winds, turbulence, seeds) with ``n_plants`` plants drawn by their own
    Latin hypercube over the ``[turbine]`` ranges and assigned to the samples in turn (sample ``i``
    gets plant ``i % n_plants``): each plant meets ``samples/n_plants`` winds, and the runs need only
    ``n_plants`` per-plant trims (a trim costs seconds per distinct plant)."""
    import dataclasses

    from jaxwind import study as st

    n_plants = N_PLANTS if n_plants is None else n_plants
    table = st.sample_inputs(study)
    plants = st.sample_inputs(dataclasses.replace(study, samples=n_plants))
    j = table["sample"].to_numpy() % n_plants
    for col in plants.columns:
        if col.startswith("turbine."):
            table[col] = plants[col].to_numpy()[j]
    return table


def nominal_table(table):
    """The sample table with every randomised turbine parameter at the benchmark's value."""
    out = table.copy()
    for col, (_, _, value) in PARAMETERS.items():
        if col in out:
            out[col] = value
    return out


def _clusters(df):
    return df["plant_id"].to_numpy() if "plant_id" in df else df["sample"].to_numpy()


def paired(df):
    """Perturbed rows with their nominal twin's figures (``<figure>_nominal``) and ``failed``/``failed_nominal``
    (``df`` carries the endpoint's ``failed``: ``load_runs``)."""
    pert = df[df.plant == "perturbed"]
    keep = [c for c in ("failed", "failure_cause", "gen_speed_rms_error", "C2", "max_overspeed", "pitch_travel_deg")
            if c in df]
    nom = df[df.plant == "nominal"][["controller", "sample", *keep]]
    return pert.merge(nom, on=["controller", "sample"], suffixes=("", "_nominal"), validate="one_to_one")


def _rate(x):
    k, n = int(np.sum(x)), len(x)
    if n == 0:
        return 0, 0, np.nan, np.nan, np.nan
    lo, hi = wilson_interval(k, n)
    return k, n, (k / n if n else np.nan), float(lo), float(hi)


def _subsets(g):
    reg = region_of(g.wind_speed)
    return [("all", g)] + [(r, g[reg == r]) for r, _, _ in REGIONS if (reg == r).any()]


def failure_by_region(df, seed=0):
    """Per controller and region (and all): failures on the perturbed and the nominal plants (Wilson
    intervals) and the paired difference perturbed - nominal: the exact McNemar test of the
    discordant pairs (``analysis.paired_failure_test``: its p and conditional exact 95 % interval) and
    the 95 % bootstrap interval resampling plants (``analysis.cluster_bootstrap_mean``)."""
    p = paired(df)
    rows = []
    for ctrl, g in p.groupby("controller", sort=False):
        for label, sub in _subsets(g):
            k, n, rate, lo, hi = _rate(sub.failed.to_numpy())
            kn, _, rate_n, lo_n, hi_n = _rate(sub.failed_nominal.to_numpy())
            t = analysis.paired_failure_test(sub.failed.to_numpy(bool), sub.failed_nominal.to_numpy(bool))
            d = sub.failed.to_numpy(float) - sub.failed_nominal.to_numpy(float)
            _, blo, bhi, nc = analysis.cluster_bootstrap_mean(d, _clusters(sub), N_BOOT, seed)
            rows.append({"controller": ctrl, "region": label, "runs": n, "plants": nc, "failed": k, "rate": rate,
                         "ci_low": lo, "ci_high": hi, "failed nominal": kn, "rate nominal": rate_n,
                         "ci_low nominal": lo_n, "ci_high nominal": hi_n, "perturbed only": t["a_only"],
                         "nominal only": t["b_only"], "difference": t["difference"], "diff_low": t["ci_low"],
                         "diff_high": t["ci_high"], "p_exact": t["p_exact"], "diff_low_cluster": blo,
                         "diff_high_cluster": bhi})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# The joint regression of each outcome on the six parameters and the mean wind
# --------------------------------------------------------------------------------------------
def scales(df):
    """The predictors' standardisation (``TERMS``): mean and standard deviation of each term (its log10
    for stiffness and damping) over the perturbed runs of one controller (every controller ran the
    same samples)."""
    pert = df[df.plant == "perturbed"] if "plant" in df else df
    first = pert[pert.controller == pert.controller.iloc[0]] if "controller" in pert else pert
    rows = []
    for term, (col, how) in TERMS.items():
        x = first[col].to_numpy(float)
        x = np.log10(x) if how == "log" else x
        rows.append({"term": term, "column": col, "transform": "log10" if how == "log" else "none",
                     "mean": float(x.mean()), "sd": float(x.std(ddof=1))})
    return pd.DataFrame(rows)


def design(df, sc, turbulence=True):
    """The regression's design matrix of the rows of ``df``: the standardised ``TERMS`` (``sc`` from
    ``scales``) and, with ``turbulence``, indicators of the classes after the first (an adjustment)."""
    X = pd.DataFrame(index=df.index)
    for r in sc.itertuples():
        x = df[r.column].to_numpy(float)
        x = np.log10(x) if r.transform == "log10" else x
        X[r.term] = (x - r.mean) / r.sd
    if turbulence and "turbulence" in df:
        classes = sorted(set(df["turbulence"].astype(str)))
        for c in classes[1:]:
            X[f"turbulence {c}"] = (df["turbulence"].astype(str) == c).to_numpy(float)
    return X


def fit_regression(y, X, groups, kind, min_events=MIN_EVENTS):
    """One regression of ``y`` on ``X`` (a constant added) with standard errors clustered by ``groups``
    (statsmodels ``cov_type="cluster"``): ``kind`` "logistic" (``y`` 0/1) or "linear". Returns
    ``(result, status)``: ``(None, reason)`` where a logistic fit is not possible: fewer than
    ``min_events`` runs of either outcome ("too few failures to fit"), or separation (a parameter
    predicts the outcome perfectly: no finite estimate)."""
    import statsmodels.api as sm
    from statsmodels.tools.sm_exceptions import ConvergenceWarning, PerfectSeparationError, PerfectSeparationWarning

    y = np.asarray(y, float)
    Xc = sm.add_constant(np.asarray(X, float), has_constant="add")
    g = np.asarray(groups)
    keep = [0] + [j + 1 for j in range(Xc.shape[1] - 1) if np.ptp(Xc[:, j + 1]) > 0]
    Xc = Xc[:, keep]
    if kind == "logistic":
        events = int(y.sum())
        if events < min_events:
            return None, f"too few failures to fit ({events} of {y.size})"
        if y.size - events < min_events:
            return None, f"too few runs without failure to fit ({events} of {y.size} failed)"
        with warnings.catch_warnings():
            warnings.simplefilter("error", PerfectSeparationWarning)
            warnings.simplefilter("error", ConvergenceWarning)
            try:
                res = sm.Logit(y, Xc).fit(disp=0, maxiter=200, cov_type="cluster", cov_kwds={"groups": g})
            except (PerfectSeparationError, PerfectSeparationWarning, ConvergenceWarning, np.linalg.LinAlgError):
                return None, f"too few failures to fit (separation; {events} of {y.size})"
        if not np.all(np.isfinite(res.bse)) or np.max(np.abs(res.params)) > 20:
            return None, f"too few failures to fit (quasi-separation; {events} of {y.size})"
        return (res, keep), "fit"
    if kind != "linear":
        raise ValueError(f"kind must be 'logistic' or 'linear', got {kind!r}")
    if y.size < Xc.shape[1] + 2:
        return None, f"too few runs to fit ({y.size})"
    res = sm.OLS(y, Xc).fit(cov_type="cluster", cov_kwds={"groups": g})
    return (res, keep), "fit"


#: the outcomes of ``effects``: name -> (kind, unit of the coefficients)
OUTCOMES = {"failure": ("logistic", "log-odds per SD"),
            "RMS speed error": ("linear", "rad/s per SD"),
            "log10 drift margin": ("linear", "log10(s) per SD")}


def _outcome(sub, outcome):
    """The rows and the response of ``outcome`` (``OUTCOMES``) among the perturbed runs ``sub``."""
    if outcome == "failure":
        return sub, sub.failed.to_numpy(float)
    if outcome == "RMS speed error":
        ok = sub[~sub.failed.to_numpy(bool) & np.isfinite(sub.gen_speed_rms_error.to_numpy(float))]
        return ok, ok.gen_speed_rms_error.to_numpy(float)
    m = sub["xi_drift_margin_s"].to_numpy(float) if "xi_drift_margin_s" in sub else np.full(len(sub), np.nan)
    ok = sub[np.isfinite(m) & (m > 0)]
    return ok, np.log10(ok.xi_drift_margin_s.to_numpy(float))


def effects(df, min_events=MIN_EVENTS, confidence=0.95):
    """Per controller, region (all, near rated, full load) and outcome (``OUTCOMES``; the drift margin
    for the adaptive arms only): the joint regression's coefficient of every term (``TERMS`` per standard
    deviation of ``scales``, the turbulence classes), with its cluster-robust standard error, ``confidence``
    interval and p; one row ``status`` per fit that could not be made (no coefficients)."""
    from scipy import stats

    sc = scales(df)
    pert = df[df.plant == "perturbed"] if "plant" in df else df
    z = stats.norm.ppf(0.5 + confidence / 2)
    rows = []
    for ctrl, g in pert.groupby("controller", sort=False):
        for label, sub in _subsets(g):
            for outcome, (kind, unit) in OUTCOMES.items():
                if outcome == "log10 drift margin" and ctrl not in ADAPTIVE:
                    continue
                rows_, y = _outcome(sub, outcome)
                base = {"controller": ctrl, "region": label, "outcome": outcome, "model": kind, "unit": unit,
                        "runs": len(rows_), "failed": int(sub.failed.sum()), "plants": int(len(set(_clusters(rows_))))}
                if outcome == "failure" and len(rows_) == 0:
                    continue
                X = design(rows_, sc, turbulence=True)
                if len(rows_):
                    fit, status = fit_regression(y, X, _clusters(rows_), kind, min_events)
                else:
                    fit, status = None, ("no finite drift margin (xi did not grow)" if outcome == "log10 drift margin"
                                         else "no valid run")
                if fit is None:
                    rows.append({**base, "status": status, "term": "", "estimate": np.nan, "se": np.nan,
                                 "ci_low": np.nan, "ci_high": np.nan, "p": np.nan})
                    continue
                res, keep = fit
                names = ["intercept"] + list(X.columns)
                for j, col in enumerate(keep):
                    b, se, p = float(res.params[j]), float(res.bse[j]), float(res.pvalues[j])
                    rows.append({**base, "status": status, "term": names[col], "estimate": b, "se": se,
                                 "ci_low": b - z * se, "ci_high": b + z * se, "p": p})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Equivalence in full load: "robust to model uncertainty"
# --------------------------------------------------------------------------------------------
def tost(low, high, margin):
    """Two one-sided tests read from a ``1 - 2 alpha`` interval ``[low, high]`` of a difference against
    +/- ``margin``: "equivalent" (inside), "beyond the margin" (entirely outside: the difference exceeds
    it), else "inconclusive"."""
    if not (np.isfinite(low) and np.isfinite(high) and np.isfinite(margin)):
        return "inconclusive"
    if -margin < low and high < margin:
        return "equivalent"
    if low >= margin or high <= -margin:
        return "beyond the margin"
    return "inconclusive"


def failure_difference_interval(failed, failed_nominal, clusters, confidence=EQ_CONFIDENCE, seed=0):
    """The ``confidence`` interval of the paired failure-rate difference perturbed - nominal used by the
    equivalence test: the hull of the exact conditional McNemar interval (``analysis.paired_failure_test``)
    and the bootstrap by plant (``analysis.cluster_bootstrap_mean``); with no discordant pair both are a
    point, and the interval is +/- the exact one-sided upper limit of the discordant share (the
    difference is never larger: ``|a_only - b_only| <= a_only + b_only``). Returns ``(difference, low, high,
    discordant pairs, pairs)``."""
    a, b = np.asarray(failed, bool), np.asarray(failed_nominal, bool)
    t = analysis.paired_failure_test(a, b, confidence=confidence)
    _, blo, bhi, _ = analysis.cluster_bootstrap_mean(a.astype(float) - b.astype(float), clusters, N_BOOT, seed,
                                                     confidence=confidence)
    m, n = t["a_only"] + t["b_only"], t["n_pairs"]
    if m == 0:
        u = 1.0 - (1.0 - confidence) ** (1.0 / n) if n else np.nan  # P(no discordant pair in n) = 1 - confidence
        return 0.0, -u, u, 0, n
    return t["difference"], min(t["ci_low"], blo), max(t["ci_high"], bhi), m, n


def equivalence(df, region=FULL, seed=0):
    """Per controller, in ``region`` (full load): the TOST of the paired perturbed - nominal differences
    (``EQ_CONFIDENCE`` intervals): the failure rate (``failure_difference_interval``) against
    +/- ``FAILURE_MARGIN``, and the RMS speed error of the pairs where both runs are valid (bootstrap by
    plant) against +/- ``RMS_MARGIN`` of its nominal mean; ``robust`` "holds" when both are equivalent,
    "does not hold" when either difference lies beyond its margin, else "not shown"."""
    p = paired(df)
    p = p[region_of(p.wind_speed) == region]
    rows = []
    for ctrl, g in p.groupby("controller", sort=False):
        d, lo, hi, m, n = failure_difference_interval(g.failed.to_numpy(bool), g.failed_nominal.to_numpy(bool),
                                                      _clusters(g), EQ_CONFIDENCE, seed)
        both = ~g.failed.to_numpy(bool) & ~g.failed_nominal.to_numpy(bool)
        both &= np.isfinite(g.gen_speed_rms_error.to_numpy(float)) & np.isfinite(g.gen_speed_rms_error_nominal.to_numpy(float))
        v = g[both]
        e = v.gen_speed_rms_error.to_numpy(float) - v.gen_speed_rms_error_nominal.to_numpy(float)
        em, elo, ehi, _ = analysis.cluster_bootstrap_mean(e, _clusters(v), N_BOOT, seed, confidence=EQ_CONFIDENCE)
        nom_mean = float(v.gen_speed_rms_error_nominal.mean()) if len(v) else np.nan
        f_res = tost(lo, hi, FAILURE_MARGIN)
        r_res = tost(elo, ehi, RMS_MARGIN * nom_mean)
        robust = ("holds" if f_res == r_res == "equivalent" else
                  "does not hold" if "beyond the margin" in (f_res, r_res) else "not shown")
        rows.append({"controller": ctrl, "region": region, "pairs": n, "plants": int(len(set(_clusters(g)))),
                     "failure difference": d, "failure diff low": lo, "failure diff high": hi, "discordant pairs": m,
                     "failure margin": FAILURE_MARGIN, "failure test": f_res, "valid pairs": int(both.sum()),
                     "rms difference": em, "rms diff low": elo, "rms diff high": ehi, "rms nominal mean": nom_mean,
                     "rms margin": RMS_MARGIN * nom_mean, "rms test": r_res, "confidence": EQ_CONFIDENCE,
                     "robust": robust})
    return pd.DataFrame(rows)


def bin_edges(x, n_bins=N_BINS):
    """Quantile edges of ``x`` (equal counts; a Latin hypercube fills each fifth equally)."""
    return np.quantile(np.asarray(x, float), np.linspace(0, 1, n_bins + 1))


def binned(df, n_bins=N_BINS, seed=0):
    """Per controller, parameter and ``n_bins`` quantile bins of the parameter (perturbed runs):
    the failure rate with its Wilson interval, and for the speed RMS error, C2 and the over-speed
    the mean over valid runs and the paired difference to the nominal twin on the pairs where both
    stayed valid (each with a 95 % bootstrap interval; ``pairs`` counts them)."""
    rng = np.random.default_rng(seed)
    p = paired(df)
    rows = []
    for col in PARAMETERS:
        edges = bin_edges(p[col], n_bins)
        idx = np.clip(np.searchsorted(edges, p[col].to_numpy(float), side="right") - 1, 0, n_bins - 1)
        for ctrl, g in p.assign(_bin=idx).groupby("controller", sort=False):
            for b in range(n_bins):
                sub = g[g._bin == b]
                k, n, rate, lo, hi = _rate(sub.failed.to_numpy())
                row = {"controller": ctrl, "parameter": col, "bin": b, "low": edges[b], "high": edges[b + 1],
                       "centre": float(np.median(sub[col])) if n else np.nan, "runs": n, "failed": k,
                       "rate": rate, "ci_low": lo, "ci_high": hi}
                valid = ~sub.failed.to_numpy()
                both = valid & ~sub.failed_nominal.to_numpy()
                for f in ("gen_speed_rms_error", "C2", "max_overspeed"):
                    m, mlo, mhi = bootstrap_mean(sub[f].to_numpy(float)[valid], N_BOOT, rng)
                    d = sub[f].to_numpy(float)[both] - sub[f + "_nominal"].to_numpy(float)[both]
                    dm, dlo, dhi = bootstrap_mean(d, N_BOOT, rng)
                    row.update({f: m, f + "_low": mlo, f + "_high": mhi, f + "_diff": dm, f + "_diff_low": dlo,
                                f + "_diff_high": dhi})
                row["pairs"] = int(both.sum())
                rows.append(row)
    return pd.DataFrame(rows)


def figure(bins, value, lo, hi, ylabel, path, scale=1.0):
    """One panel per parameter: ``value`` with its interval per bin, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharey=True)
    for ax, (col, (name, unit, nominal)) in zip(axes.ravel(), PARAMETERS.items()):
        for i, (ctrl, g) in enumerate(bins[bins.parameter == col].groupby("controller", sort=False)):
            x = g.centre.to_numpy(float) * (1 + 0.01 * (i - 2))  # a small offset keeps the bars apart
            y = g[value].to_numpy(float) * scale
            yerr = np.abs(np.vstack([y - g[lo].to_numpy(float) * scale, g[hi].to_numpy(float) * scale - y]))
            ax.errorbar(x, y, yerr=yerr, marker="o", ms=3, lw=1, capsize=2, label=ctrl)
        ax.axvline(nominal, color="k", lw=0.6, ls="--")
        if col in LOG_PARAMETERS:
            ax.set_xscale("log")
        ax.set_xlabel(f"{name} ({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel, fontsize=8)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(f"{ylabel} against each plant parameter (fifths of its range; 95 % intervals; dashed: nominal)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _table(df):
    return df.drop(columns=[c for c in df.columns if c.startswith("turbine.")], errors="ignore")


RUN_COLUMNS = ("controller", "sample", "plant_id", "plant", "wind_speed", "turbulence", "wind_seed", *PARAMETERS,
               *FIGURES, *ENDPOINT)


def load_runs(perturbed: Path, nominal: Path, duration_s: float, n_plants: int = N_PLANTS):
    """The per-run table of both plants from the two study folders' ``results.parquet``, with the failure
    endpoint of every run (``analysis.failure_endpoint`` at the horizon ``duration_s``) and ``plant_id``
    (sample mod ``n_plants``: the plant of ``sample_table``; a nominal twin keeps its perturbed run's id)."""
    parts = []
    for plant, path in (("perturbed", perturbed), ("nominal", nominal)):
        d = pd.read_parquet(path)
        parts.append(d.assign(plant=plant))
    df = pd.concat(parts, ignore_index=True)
    df["flag_code"] = df["flag_code"].astype(np.int16)
    df["plant_id"] = (df["sample"].to_numpy() % n_plants).astype(np.int32)
    # the region of a run from its wind as stored (float32), so that the stored table re-derives the endpoint
    df["wind_speed"] = df["wind_speed"].astype(np.float32).astype(float)
    df = analysis.failure_endpoint(df, duration_s=float(duration_s))
    df["turbulence"] = df["turbulence"].astype(str)
    return df[[c for c in RUN_COLUMNS if c in df.columns]]


def tables(df, dest: Path, meta: dict):
    dest.mkdir(parents=True, exist_ok=True)
    write_runs(df, dest / "runs.parquet")
    (dest / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    # the analysis reads the table as stored (float32), like readme_section and the tests
    df = pd.read_parquet(dest / "runs.parquet")
    reg = failure_by_region(df)
    reg.to_csv(dest / "failure_by_region.csv", index=False)
    scales(df).to_csv(dest / "scales.csv", index=False)
    eff = effects(df)
    eff.to_csv(dest / "effects.csv", index=False)
    eq = equivalence(df)
    eq.to_csv(dest / "equivalence.csv", index=False)
    b = binned(df)
    b.to_csv(dest / "binned.csv", index=False)
    figure(b, "rate", "ci_low", "ci_high", "failure rate", dest / "fig_failure_vs_parameters.png")
    figure(b, "gen_speed_rms_error_diff", "gen_speed_rms_error_diff_low", "gen_speed_rms_error_diff_high",
           "speed RMS error, perturbed - nominal (rad/s)", dest / "fig_speed_error_vs_parameters.png")
    figure(b, "C2", "C2_low", "C2_high", "C2 (rad/s)", dest / "fig_c2_vs_parameters.png")
    text = ["# Robustness to model uncertainty", "", readme_section(dest), "", "## Failures by region", "",
            markdown_table(reg), "", "## Equivalence in full load (TOST)", "", markdown_table(eq), "",
            "## The joint regressions (every coefficient)", "", markdown_table(eff), "",
            "## The predictors' standardisation", "", markdown_table(scales(df)), "",
            "## Against each parameter, one at a time (fifths of its range; descriptive, confounded)", "",
            markdown_table(b), ""]
    (dest / "summary.md").write_text("\n".join(text))
    return reg, b


def _pct(x):
    return f"{100 * x:+.1f}"


def _p(p):
    return "p < 0.001" if p < 0.001 else f"p = {p:.2g}" if p < 0.01 else f"p = {p:.2f}"


def effects_table(eff, outcome, regions=(FULL,)):
    """The README's table of one outcome's regression: a row per controller and region, a column per
    term of ``TERMS`` (the estimate, marked * where its 95 % interval excludes 0, with its p), or the
    reason no fit was made."""
    rows = []
    e = eff[eff.outcome == outcome]
    for (ctrl, region), g in e.groupby(["controller", "region"], sort=False):
        if region not in regions:
            continue
        row = {"controller": ctrl, "region": region.split(" (")[0], "runs": int(g.runs.iloc[0])}
        if outcome == "failure":
            row["failed"] = int(g.failed.iloc[0])
        if g.status.iloc[0] != "fit":
            row.update({t: "" for t in TERMS})
            row[next(iter(TERMS))] = g.status.iloc[0]
        else:
            by = g.set_index("term")
            for t in TERMS:
                if t not in by.index:
                    row[t] = "(constant)"
                    continue
                r = by.loc[t]
                star = "*" if (r.ci_low > 0 or r.ci_high < 0) else ""
                row[t] = f"{r.estimate:+.3g}{star} ({_p(r.p)})"
        rows.append(row)
    return pd.DataFrame(rows)


def readme_section(results_dir: Path) -> str:
    """The README's section text, from the stored files in ``results_dir`` only: ``runs.parquet``,
    ``meta.json``, ``failure_by_region.csv``, ``effects.csv``, ``equivalence.csv``."""
    results_dir = Path(results_dir)
    df = pd.read_parquet(results_dir / "runs.parquet")
    meta = json.loads((results_dir / "meta.json").read_text())
    reg = pd.read_csv(results_dir / "failure_by_region.csv").set_index(["controller", "region"])
    eff = pd.read_csv(results_dir / "effects.csv", keep_default_na=False, na_values=[""])
    eq = pd.read_csv(results_dir / "equivalence.csv")
    ctrls = list(dict.fromkeys(df.controller))
    n = int(df["sample"].nunique())
    regions = ["all"] + [r for r, _, _ in REGIONS]

    def pct(r, a="rate", lo="ci_low", hi="ci_high"):
        return f"{r[a]:.1%} ({r[lo]:.1%}-{r[hi]:.1%})"

    rows = []
    for c in ctrls:
        for region in regions:
            if (c, region) not in reg.index:
                continue
            r = reg.loc[(c, region)]
            rows.append({"controller": c, "region": region.split(" (")[0], "runs": int(r.runs),
                         "perturbed": pct(r), "nominal": pct(r, "rate nominal", "ci_low nominal", "ci_high nominal"),
                         "discordant (perturbed only / nominal only)": f"{int(r['perturbed only'])} / {int(r['nominal only'])}",
                         "difference (points, exact 95 % CI)": f"{_pct(r.difference)} ({_pct(r.diff_low)} to "
                                                              f"{_pct(r.diff_high)})",
                         "exact McNemar": _p(r.p_exact),
                         "by plant (95 % bootstrap)": f"{_pct(r.diff_low_cluster)} to {_pct(r.diff_high_cluster)}"})
    eq_rows = []
    for _, r in eq.iterrows():
        eq_rows.append({"controller": r.controller, "pairs": int(r.pairs),
                        "failure difference (points, 90 % CI)": f"{_pct(r['failure difference'])} "
                                                                f"({_pct(r['failure diff low'])} to {_pct(r['failure diff high'])})",
                        f"failures within +/- {100 * FAILURE_MARGIN:.0f} points": r["failure test"],
                        "valid pairs": int(r["valid pairs"]),
                        "RMS speed error difference (rad/s, 90 % CI by plant)":
                            f"{r['rms difference']:+.4f} ({r['rms diff low']:+.4f} to {r['rms diff high']:+.4f})",
                        f"within +/- {100 * RMS_MARGIN:.0f} % of nominal": f"{r['rms test']} (margin "
                                                                          f"{r['rms margin']:.4f} rad/s)",
                        "robust to model uncertainty": r.robust})
    ranges = "; ".join(f"{name} {df[col][df.plant == 'perturbed'].min():.3g}-{df[col][df.plant == 'perturbed'].max():.3g} "
                       f"{unit} (nominal {nom:.4g})" for col, (name, unit, nom) in PARAMETERS.items())
    missing = meta.get("not_run") or []
    load = meta.get("load_average")
    load_txt = f", load average {load[0]:.1f} at the start and {load[1]:.1f} at the end" if load else ""
    label = meta.get("label")
    text = [
        (f"**{label}.** " if label else "")
        + "`python studies/model_uncertainty.py --out runs/model_uncertainty` (the study "
        "`studies/model_uncertainty.toml`, run twice on one sample table; "
        f"{meta['wall_s'] / 60:.0f} min on the shared 2-core machine{load_txt}; tables and figures in "
        "[studies/results/model_uncertainty/](studies/results/model_uncertainty/summary.md), per-run table "
        f"`runs.parquet` with the drift margin and the failure endpoint of every run): {n} turbines x "
        f"{len(ctrls)} controllers ({', '.join(ctrls)}"
        + ("; `gs-pi` is the gain-scheduled PI of `examples/gain_scheduled_pi/`, loaded through `plugins`" if "gs-pi" in ctrls else "")
        + (f"; not run: {', '.join(missing)}" if missing else "") + "), "
        f"{meta['duration_s']:g} s (criteria from {meta.get('eval_start_s', 100):g} s), mean wind 12-25 m/s, IEC A-C "
        f"turbulence, no actuator fault; {meta['plants']} plants drawn by a Latin hypercube, each met by "
        f"{n // meta['plants']} of the winds: {ranges} (the study file says why these ranges). Every run has a twin "
        "on the nominal plant with the same wind and noise. A run *failed* by the failure endpoint of "
        "`jaxwind.analysis.failure_endpoint`: a flag, an over-speed above "
        f"{meta.get('overspeed_limit', 0.1):.0%} of rated, or (full load) the speed held below 90 % of rated for more "
        "than 60 s. Failures on the perturbed and the nominal plants (95 % Wilson intervals) and their paired "
        "difference: the exact McNemar test of the discordant pairs with its conditional exact interval, and a "
        "bootstrap that resamples plants (each plant meets several winds); near rated is 12-15 m/s here:", "",
        markdown_table(pd.DataFrame(rows)), "",
        f"**Equivalence in full load** (two one-sided tests, {EQ_CONFIDENCE:.0%} intervals of the paired perturbed - "
        f"nominal differences; margins stated before the run [choice]: the failure rate within +/- "
        f"{100 * FAILURE_MARGIN:.0f} points, the interval the hull of the exact McNemar one and the bootstrap by "
        "plant, +/- the exact upper limit of the discordant share where no pair is discordant; the RMS speed error "
        f"of the pairs where both runs are valid within +/- {100 * RMS_MARGIN:.0f} % of its nominal mean, bootstrap "
        "by plant). *Robust to model uncertainty* holds when both are equivalent, does not hold when a difference "
        "lies beyond its margin, and is not shown otherwise; it says that the plant changes little, not that the "
        "controller works (a controller that fails as often on the nominal plant is robust in this sense):", "",
        markdown_table(pd.DataFrame(eq_rows)), "",
        "**The effect of each parameter**, from one joint regression per controller and region on the six "
        "parameters standardised (per standard deviation of the drawn plants, `scales.csv`; the shaft's "
        "stiffness and damping by their log10) and the mean wind, the turbulence class as an adjustment, "
        "standard errors clustered by plant (statsmodels; every coefficient with its 95 % interval in "
        f"`effects.csv`; * the interval excludes 0; a logistic fit needs {MIN_EVENTS} runs of either outcome "
        "and no separation). Failure (logistic, log-odds per SD), in full load and near rated:", "",
        markdown_table(effects_table(eff, "failure", (FULL, REGIONS[0][0]))), "",
        "RMS speed error of the valid runs (linear, rad/s per SD), in full load and near rated:", "",
        markdown_table(effects_table(eff, "RMS speed error", (FULL, REGIONS[0][0]))), "",
        "The drift margin of the adaptive arms (linear on log10 of `xi_drift_margin_s`, per SD; a negative "
        "coefficient is a plant that speeds the drift up), all winds:", "",
        markdown_table(effects_table(eff, "log10 drift margin", ("all",))), "",
        "The p-values are not corrected for the number of terms and fits (about one term in twenty passes "
        "p < 0.05 by chance); an effect worth a claim is one whose interval excludes 0 by a clear margin and "
        "recurs across controllers or regions.", "",
        "The one-at-a-time fifths of each parameter's range (`binned.csv`, `fig_failure_vs_parameters.png`, "
        "`fig_speed_error_vs_parameters.png`) stay as a descriptive figure only: the six parameters vary "
        "together, so a fifth's contrast is confounded with the others; the claims above come from the "
        "regressions and the paired tests.",
    ]
    return "\n".join(text) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/model_uncertainty"), help="study folders (resumable)")
    ap.add_argument("--tables", type=Path, default=RESULTS, help="where the tables go")
    ap.add_argument("--study", type=Path, default=STUDY)
    ap.add_argument("--samples", type=int, default=None, help="override study.samples (a smaller test)")
    ap.add_argument("--plants", type=int, default=None, help=f"override the number of plants (default {N_PLANTS})")
    ap.add_argument("--duration", type=float, default=None, help="override study.duration_s (a smaller test)")
    ap.add_argument("--controllers", default=None,
                    help="only these controller labels, comma-separated, run in this order")
    ap.add_argument("--label", default=None, help="a label the README block starts with (a smaller run)")
    ap.add_argument("--tables-only", action="store_true", help="only the tables of finished runs")
    ap.add_argument("--devices", type=int, default=1, help="JAX CPU devices to shard each chunk over")
    args = ap.parse_args(argv)
    import dataclasses

    from jaxwind import study as st

    study = st.load_study(args.study)
    over = {k: v for k, v in (("samples", args.samples), ("duration_s", args.duration)) if v is not None}
    if over:
        study = dataclasses.replace(study, **over, chunk_size=min(study.chunk_size, over.get("samples", study.samples)))
    if args.controllers:
        want = [c.strip() for c in args.controllers.split(",")]
        by_label = {s.label: s for s in study.controllers}
        unknown = [c for c in want if c not in by_label]
        if unknown:
            raise SystemExit(f"unknown controller label(s) {unknown}; the study's: {list(by_label)}")
        specs = [by_label[c] for c in want]  # run in the order given
        study = dataclasses.replace(study, controllers=tuple(specs) if isinstance(study.controllers, tuple) else specs)
    n_plants = args.plants or N_PLANTS
    meta_path = args.out / "wall.json"
    if not args.tables_only:
        if args.devices > 1:
            import jaxwind

            jaxwind.use_cpu_devices(args.devices)
        t0 = time.time()
        load0 = os.getloadavg()[0]
        table = sample_table(study, n_plants)
        # one controller at a time, its perturbed and its nominal runs together: an interrupted run keeps
        # complete pairs for the controllers it finished (each folder resumes)
        for spec in study.controllers:
            one = dataclasses.replace(study, controllers=(spec,) if isinstance(study.controllers, tuple) else [spec])
            st.run_study(one, args.out / spec.label / "perturbed", table=table, kind="perturbed", desc=f"{spec.label} perturbed")
            st.run_study(one, args.out / spec.label / "nominal", table=nominal_table(table), kind="nominal",
                         desc=f"{spec.label} nominal")
            args.out.mkdir(parents=True, exist_ok=True)
            meta_path.write_text(json.dumps({"wall_s": time.time() - t0, "load_average": [load0, os.getloadavg()[0]]}))
    wall = json.loads(meta_path.read_text())
    done = [s.label for s in study.controllers if (args.out / s.label / "nominal" / "results.parquet").exists()]
    if not done:
        raise SystemExit(f"no controller has finished both plants in {args.out}")
    df = pd.concat([load_runs(args.out / c / "perturbed" / "results.parquet", args.out / c / "nominal" / "results.parquet",
                              study.duration_s, n_plants) for c in done], ignore_index=True)
    df = df[[c for c in RUN_COLUMNS if c in df.columns]]
    meta = {"samples": int(df["sample"].nunique()), "plants": n_plants, "duration_s": study.duration_s,
            "eval_start_s": study.eval_start_s, "wall_s": wall["wall_s"], "load_average": wall.get("load_average"),
            "controllers": done, "not_run": [s.label for s in study.controllers if s.label not in done],
            "runs": len(df), "overspeed_limit": study.endpoint_overspeed, "study": "studies/model_uncertainty.toml",
            "failure_margin": FAILURE_MARGIN, "rms_margin": RMS_MARGIN, "equivalence_confidence": EQ_CONFIDENCE}
    if args.label:
        meta["label"] = args.label
    reg, _ = tables(df, args.tables, meta)
    print(markdown_table(reg))
    print(readme_section(args.tables))


if __name__ == "__main__":
    main()
