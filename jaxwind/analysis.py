"""Statistics and reports of a Monte Carlo study (``results.parquet``).

- ``summarize``: mean, standard deviation and percentiles per controller and fault kind;
- ``exceedance``: probability that a figure exceeds a threshold, with Wilson score intervals;
- ``paired_differences``: per-sample differences between controllers (common random numbers) with
  percentile-bootstrap intervals;
- ``bound_statistics``: the empirical ultimate bound of |Z| against the theoretical one;
- by operating region (``OPERATING_REGIONS``: below rated, near rated, full load, by mean wind):
  ``operating_region``, ``spans_regions``, ``summarize_by_region``, ``exceedance_by_region``,
  ``flag_counts_by_region``; paired comparisons that count failures: ``failure_rate_differences``
  (paired failure-rate difference with its interval) and ``failure_aware_differences`` (valid pairs
  beside a failure counted as the worst value, dropped pairs counted); ``site_weights`` (Rayleigh
  weights of the DLC's wind bins);
- the failure endpoint and time to failure: ``failure_endpoint`` (one definition for every study:
  a flag, an over-speed above the threshold, or in full load the speed held below 90 % of rated for
  more than 60 s; ``metrics.FailureEndpoint``), ``survival_curve`` (Kaplan-Meier with log-log
  intervals), ``survival_table`` (per controller and region, the share failed at given times);
- inference for small and paired data: ``paired_failure_test`` (exact McNemar test and the
  conditional exact interval of a paired difference of failure rates), ``cluster_bootstrap_mean``
  (resampling whole clusters, e.g. plants), ``small_sample_interval`` (t or BCa for n <= 10);
- ``write_report``: ``report.md`` and a self-contained ``report.html`` with tables and figures.
"""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path
from typing import Dict, Iterable, List, Optional

import numpy as np
import pandas as pd

from . import _io
from .endpoint import ENDPOINT_CAUSES, FULL_LOAD_REGION, failure_endpoint  # noqa: F401 (public here too)
from .regions import OPERATING_REGIONS, operating_region  # noqa: F401 (public here too)

#: Figures summarised by default, when present.
FIGURES = ("C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "pitch_travel_deg",
           "max_pitch_rate_deg_s", "time_at_rate_limit_s", "del_shaft_torque", "del_tower_base_moment",
           "z_ultimate", "z_bound_max_abs", "a_obs_max_abs", "xi_max_abs", "a_hat_max_abs")
PERCENTILES = (5, 50, 95, 99)


def _figures(df, figures):
    figs = FIGURES if figures is None else tuple(figures)
    return [f for f in figs if f in df.columns and df[f].notna().any()]


def _groups(df):
    """(controller, fault kind) groups, plus an 'all' fault kind."""
    both = pd.concat([df, df.assign(fault_kind="all")], ignore_index=True)
    return both.groupby(["controller", "fault_kind"], sort=False)


def summarize(df: pd.DataFrame, figures: Optional[Iterable[str]] = None) -> pd.DataFrame:
    """Long table: controller, fault_kind, figure, n, mean, std, p5, p50, p95, p99.

    Flagged (diverged) runs are left out of the figures and counted in ``n_flagged``.
    """
    rows = []
    for (ctrl, kind), g in _groups(df):
        ok = g[~g["flagged"].astype(bool)] if "flagged" in g else g
        for f in _figures(df, figures):
            x = ok[f].to_numpy(float)
            x = x[np.isfinite(x)]
            if len(x) == 0 and len(ok):
                continue  # a figure this controller does not report
            row = {"controller": ctrl, "fault_kind": kind, "figure": f, "n": len(x),
                   "n_flagged": int(len(g) - len(ok)),
                   "mean": np.mean(x) if len(x) else np.nan, "std": np.std(x, ddof=1) if len(x) > 1 else np.nan}
            for p in PERCENTILES:
                row[f"p{p}"] = np.percentile(x, p) if len(x) else np.nan
            rows.append(row)
    return pd.DataFrame(rows)


def wilson_interval(k, n, z: float = 1.959963984540054):
    """Wilson score interval of a binomial proportion k/n (arrays allowed)."""
    k = np.asarray(k, float)
    n = np.asarray(n, float)
    p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    # exactly 0 (1) at k = 0 (k = n), not a rounding error away from it
    lo = np.where(k <= 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    hi = np.where(k >= n, 1.0, np.clip(centre + half, 0.0, 1.0))
    return lo, hi


def exceedance(df: pd.DataFrame, thresholds: Dict[str, float]) -> pd.DataFrame:
    """P(figure > threshold) per controller and fault kind, with 95 % Wilson intervals.

    A flagged (diverged) run counts as an exceedance: it is a failure of the design.
    """
    rows = []
    for (ctrl, kind), g in _groups(df):
        flagged = g["flagged"].astype(bool).to_numpy() if "flagged" in g else np.zeros(len(g), bool)
        for f, thr in thresholds.items():
            if f not in g:
                raise ValueError(f"thresholds.{f}: no such figure in the results; figures: {sorted(FIGURES)}")
            x = g[f].to_numpy(float)
            k = int(np.sum((x > thr) | flagged))
            n = len(g)
            lo, hi = wilson_interval(k, n)
            rows.append({"controller": ctrl, "fault_kind": kind, "figure": f, "threshold": thr,
                         "exceed": k, "n": n, "probability": k / n, "ci_low": float(lo), "ci_high": float(hi)})
    return pd.DataFrame(rows)


def paired_differences(df: pd.DataFrame, figures: Optional[Iterable[str]] = None, baseline: Optional[str] = None,
                       n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Mean of (controller - baseline) over the same samples, with a 95 % bootstrap interval.

    Pairs are matched on ``sample``; a pair with a flagged run on either side is left out.
    """
    baseline, others = _baseline_and_others(df, baseline)
    rng = np.random.default_rng(seed)
    base = df[df["controller"] == baseline].set_index("sample")
    rows = []
    for other in others:
        oth = df[df["controller"] == other].set_index("sample")
        common = base.index.intersection(oth.index)
        ok = ~(base.loc[common, "flagged"].astype(bool).to_numpy() | oth.loc[common, "flagged"].astype(bool).to_numpy())
        for kind in ["all"] + sorted(set(base.loc[common, "fault_kind"])):
            sel = ok & ((base.loc[common, "fault_kind"].to_numpy() == kind) | (kind == "all"))
            for f in _figures(df, figures):
                d = oth.loc[common, f].to_numpy(float)[sel] - base.loc[common, f].to_numpy(float)[sel]
                d = d[np.isfinite(d)]
                if len(d) == 0:
                    continue
                mean, lo, hi = bootstrap_mean(d, n_boot, rng)
                rows.append({"controller": other, "baseline": baseline, "fault_kind": kind, "figure": f,
                             "n_pairs": len(d), "mean_difference": mean, "ci_low": lo, "ci_high": hi,
                             "share_better": float(np.mean(d < 0))})
    return pd.DataFrame(rows)


def bootstrap_mean(d, n_boot: int, rng) -> tuple:
    """The mean of the finite values of ``d`` and its 95 % percentile-bootstrap interval
    (``n_boot`` resamples drawn from the NumPy generator ``rng``); NaNs when none is finite."""
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return np.nan, np.nan, np.nan
    boots = d[rng.integers(0, d.size, size=(n_boot, d.size))].mean(axis=1)
    return float(d.mean()), float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))


def bound_statistics(df: pd.DataFrame) -> pd.DataFrame:
    """For controllers that report the proof's bound: the share of runs whose empirical ultimate
    bound of |Z| (max over the last quarter of the window, ``z_ultimate``) lies inside the
    theoretical bound ``sqrt(2*c2/c1)`` from the observed ``a`` (``z_bound_max_abs``), and the
    distribution of their ratio."""
    if "z_ultimate" not in df or "z_bound_max_abs" not in df:
        return pd.DataFrame()
    rows = []
    for (ctrl, kind), g in _groups(df):
        g = g[g["z_bound_max_abs"].notna() & (g["z_bound_max_abs"] > 0)]
        if g.empty:
            continue
        ok = g[~g["flagged"].astype(bool)]
        ratio = (ok["z_ultimate"] / ok["z_bound_max_abs"]).to_numpy(float)
        inside = int(np.sum(ratio <= 1.0))
        lo, hi = wilson_interval(inside, len(ok)) if len(ok) else (np.nan, np.nan)
        rows.append({"controller": ctrl, "fault_kind": kind, "n": len(ok), "n_flagged": len(g) - len(ok),
                     "share_inside": inside / len(ok) if len(ok) else np.nan,
                     "ci_low": float(lo), "ci_high": float(hi),
                     "ratio_p50": np.median(ratio) if len(ratio) else np.nan,
                     "ratio_p95": np.percentile(ratio, 95) if len(ratio) else np.nan,
                     "ratio_max": ratio.max() if len(ratio) else np.nan})
    return pd.DataFrame(rows)


def flag_counts(df: pd.DataFrame, by: Optional[str] = None) -> pd.DataFrame:
    """Runs that diverged or left the valid range, per controller and fault kind (with an "all"
    kind) or, with ``by``, per controller and value of that column (in its sort order), with the
    share and its 95 % Wilson interval, and one column of counts per cause (``metrics.FLAG_REASONS``,
    short)."""
    from .metrics import FLAG_REASONS

    key = "fault_kind" if by is None else by
    groups = _groups(df) if by is None else df.groupby(["controller", by], sort=True, observed=True)
    rows = []
    for (ctrl, value), g in groups:
        flagged = g["flagged"].astype(bool)
        k, n = int(flagged.sum()), len(g)
        lo, hi = wilson_interval(k, n)
        row = {"controller": ctrl, key: value if by is None else str(value), "n": n, "flagged": k,
               "share": k / n if n else np.nan, "ci_low": float(lo), "ci_high": float(hi)}
        codes = g.loc[flagged, "flag_code"].value_counts() if "flag_code" in g else pd.Series(dtype=int)
        for code, reason in FLAG_REASONS.items():
            if code and code in codes.index:
                row[flag_cause(code)] = int(codes[code])
        rows.append(row)
    out = pd.DataFrame(rows)
    causes = [flag_cause(c) for c in FLAG_REASONS if c and flag_cause(c) in out]
    return out.fillna({c: 0 for c in causes}).astype({c: int for c in causes})


#: Short names of the flag causes (columns of ``flag_counts``).
_CAUSES = {1: "non-finite", 2: "over-speed", 3: "relative wind", 4: "tip-speed ratio", 5: "stall",
           6: "sign reversal", 7: "controller non-finite"}


def flag_cause(code: int) -> str:
    """The short name of a flag code (see ``metrics.FLAG_REASONS`` for the long one)."""
    return _CAUSES.get(int(code), f"code {int(code)}")


# --------------------------------------------------------------------------------------------
# Operating regions and failure-aware paired comparisons
# --------------------------------------------------------------------------------------------
#: Figures where a higher value is better (the worst value of a failed run is then the lowest).
HIGHER_IS_BETTER = frozenset({"mean_power", "min_speed_ratio"})
#: The figures that matter in each region (issue 21): power and C1 below rated, speed regulation,
#: over-speed, torsion, pitch duty and loads near rated and in full load.
REGION_FIGURES = {
    "below rated": ("C1", "mean_power", "C3", "gen_speed_rms_error", "C2"),
    "near rated": ("gen_speed_rms_error", "max_overspeed", "C1", "C2", "pitch_travel_deg",
                   "max_pitch_rate_deg_s", "time_at_rate_limit_s", "del_shaft_torque", "del_tower_base_moment"),
    "full load": ("gen_speed_rms_error", "max_overspeed", "C2", "pitch_travel_deg", "max_pitch_rate_deg_s",
                  "time_at_rate_limit_s", "del_shaft_torque", "del_tower_base_moment"),
}


def region_labels(df: pd.DataFrame, regions=OPERATING_REGIONS, column: str = "wind_speed") -> list:
    """The regions (labels, in their order) that the runs of ``df`` fall in; ``[]`` without ``column``."""
    if column not in df:
        return []
    present = set(operating_region(df[column].to_numpy(float), regions))
    return [r[0] for r in regions if r[0] in present]


def spans_regions(df: pd.DataFrame, regions=OPERATING_REGIONS, column: str = "wind_speed") -> bool:
    """True when the mean winds of ``df`` fall in more than one operating region."""
    return len(region_labels(df, regions, column)) > 1


def with_region(df: pd.DataFrame, regions=OPERATING_REGIONS, column: str = "wind_speed") -> pd.DataFrame:
    """A copy of ``df`` with a ``region`` column (``operating_region`` of ``column``; ``"all"`` when
    the table has no such column)."""
    out = df.copy()
    out["region"] = operating_region(out[column].to_numpy(float), regions) if column in out else "all"
    return out


def _by_region(df, fn, regions, column, all_label="all"):
    """``fn(subset)`` for the whole table (region ``all_label``) and, when the study spans more than
    one region, for each region; the tables stacked with a ``region`` column first."""
    parts = [fn(df).assign(region=all_label)]
    if spans_regions(df, regions, column):
        reg = operating_region(df[column].to_numpy(float), regions)
        for label in region_labels(df, regions, column):
            part = fn(df[reg == label])
            if not part.empty:
                parts.append(part.assign(region=label))
    out = pd.concat([p for p in parts if not p.empty], ignore_index=True) if any(not p.empty for p in parts) \
        else pd.DataFrame()
    return out[["region"] + [c for c in out.columns if c != "region"]] if not out.empty else out


def summarize_by_region(df: pd.DataFrame, figures: Optional[Iterable[str]] = None, regions=OPERATING_REGIONS,
                        column: str = "wind_speed") -> pd.DataFrame:
    """``summarize`` for all runs (region ``"all"``) and, when the mean winds span more than one
    region, per operating region (a ``region`` column first)."""
    return _by_region(df, lambda g: summarize(g, figures), regions, column)


def exceedance_by_region(df: pd.DataFrame, thresholds: Dict[str, float], regions=OPERATING_REGIONS,
                         column: str = "wind_speed") -> pd.DataFrame:
    """``exceedance`` (a flagged run exceeds) for all runs and per operating region (see
    ``summarize_by_region``)."""
    return _by_region(df, lambda g: exceedance(g, thresholds), regions, column)


def flag_counts_by_region(df: pd.DataFrame, regions=OPERATING_REGIONS, column: str = "wind_speed") -> pd.DataFrame:
    """``flag_counts`` for all runs and per operating region (see ``summarize_by_region``)."""
    return _by_region(df, flag_counts, regions, column)


def site_weights(wind_speed, bins_m_s=tuple(range(4, 25, 2)), iec_class: str = "I", **weibull) -> np.ndarray:
    """Per-run weights (summing to 1) that turn a mean over runs into a mean over a site's wind: the
    run's bin of ``bins_m_s`` (centres, m/s; default the DLC 1.2 bins of ``jaxwind.study.DLCSpec``) gets
    the bin's probability ``loads.weibull_bin_weights`` (Rayleigh of ``iec_class``, or the Weibull of
    ``weibull``: ``mean_speed``/``scale``, ``k``), shared by the runs in that bin. Runs outside the bins
    get 0; the weights are renormalised over the bins that hold runs."""
    from .loads import weibull_bin_weights

    v = np.asarray(wind_speed, float)
    centres = np.asarray(bins_m_s, float)
    kw = dict(weibull) if weibull else {"iec_class": iec_class}
    w_bin = weibull_bin_weights(centres, **kw)
    mid = 0.5 * (centres[1:] + centres[:-1])
    edges = np.concatenate([[max(0.0, centres[0] - (mid[0] - centres[0]))], mid,
                            [centres[-1] + (centres[-1] - mid[-1])]])
    idx = np.searchsorted(edges, v, side="right") - 1
    inside = (idx >= 0) & (idx < centres.size) & np.isfinite(v)
    idx = np.where(inside, idx, 0)
    count = np.bincount(idx[inside], minlength=centres.size).astype(float)
    w = np.where(inside, w_bin[idx] / np.maximum(count[idx], 1.0), 0.0)
    total = w.sum()
    return w / total if total > 0 else w


def _baseline_and_others(df, baseline):
    """``baseline`` (default: the first controller of ``df``) and the other controllers, in order."""
    labels = list(dict.fromkeys(df["controller"]))
    baseline = labels[0] if baseline is None else baseline
    if baseline not in labels:
        raise ValueError(f"baseline {baseline!r} is not among the controllers {labels}")
    return baseline, [c for c in labels if c != baseline]


def _pairs(df, baseline, other):
    base = df[df["controller"] == baseline].set_index("sample")
    oth = df[df["controller"] == other].set_index("sample")
    common = base.index.intersection(oth.index)
    return base.loc[common], oth.loc[common]


def _flags(frame):
    """The failures of the runs of ``frame``: the endpoint's ``failed`` (``failure_endpoint``) where the
    table has it, else the flags."""
    for col in ("failed", "flagged"):
        if col in frame:
            return frame[col].astype(bool).to_numpy()
    return np.zeros(len(frame), bool)


def _pair_groups(base, regions, column, by_fault, spans):
    """``(region, fault_kind, mask)`` over the pairs: all, per region (when ``spans``), per fault kind,
    and per (region, fault kind)."""
    n = len(base)
    reg = operating_region(base[column].to_numpy(float), regions) if column in base else np.full(n, "all", object)
    kinds = ["all"] + (sorted(set(base["fault_kind"].astype(str))) if by_fault and "fault_kind" in base else [])
    fk = base["fault_kind"].astype(str).to_numpy() if "fault_kind" in base else np.full(n, "all", object)
    labels = ["all"] + ([r[0] for r in regions if r[0] in set(reg)] if spans else [])
    for r in labels:
        rmask = np.ones(n, bool) if r == "all" else reg == r
        for k in kinds:
            mask = rmask & ((fk == k) if k != "all" else True)
            if mask.any():
                yield r, k, mask


def failure_rate_differences(df: pd.DataFrame, baseline: Optional[str] = None, regions=OPERATING_REGIONS,
                             column: str = "wind_speed", by_fault: bool = True, weights=None,
                             n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """The paired difference of the failure (flag) rate of each controller against ``baseline`` on the
    same samples, per region (when the study spans more than one) and fault kind (``"all"`` on each
    axis too): ``failed``/``failed_baseline`` (n), each rate with its 95 % Wilson interval, and the
    mean of ``flag - flag_baseline`` over the pairs with its 95 % paired bootstrap interval
    (``bootstrap_mean``; both 0 when neither failed). ``weights`` (per sample, e.g. ``site_weights``):
    site-weighted rates (the bootstrap of the weighted indicators; Wilson intervals then left out)."""
    baseline, others = _baseline_and_others(df, baseline)
    rng = np.random.default_rng(seed)
    spans = spans_regions(df, regions, column)
    rows = []
    for other in others:
        base, oth = _pairs(df, baseline, other)
        fb, fo = _flags(base).astype(float), _flags(oth).astype(float)
        w = None if weights is None else _sample_weights(weights, base.index)
        for region, kind, m in _pair_groups(base, regions, column, by_fault, spans):
            n = int(m.sum())
            row = {"controller": other, "baseline": baseline, "region": region, "fault_kind": kind, "n_pairs": n,
                   "failed": int(fo[m].sum()), "failed_baseline": int(fb[m].sum())}
            if w is None:
                lo, hi = wilson_interval(row["failed"], n)
                blo, bhi = wilson_interval(row["failed_baseline"], n)
                mean, dlo, dhi = bootstrap_mean(fo[m] - fb[m], n_boot, rng)
                row.update(rate=fo[m].mean(), rate_ci_low=float(lo), rate_ci_high=float(hi),
                           rate_baseline=fb[m].mean(), rate_baseline_ci_low=float(blo),
                           rate_baseline_ci_high=float(bhi))
            else:
                wm = w[m] / w[m].sum() if w[m].sum() > 0 else w[m]
                mean, dlo, dhi = bootstrap_mean(n * wm * (fo[m] - fb[m]), n_boot, rng)
                row.update(rate=float(np.sum(wm * fo[m])), rate_baseline=float(np.sum(wm * fb[m])))
            row.update(rate_difference=mean, ci_low=dlo, ci_high=dhi)
            rows.append(row)
    return pd.DataFrame(rows)


def _sample_weights(weights, index):
    """Per-pair weights from a Series indexed by sample, or an array in the order of the samples."""
    if isinstance(weights, pd.Series):
        return weights.reindex(index).to_numpy(float)
    w = np.asarray(weights, float)
    if w.shape != (len(index),):
        raise ValueError(f"weights must be a Series indexed by sample or one value per pair "
                         f"({len(index)}), got shape {w.shape}")
    return w


def worst_values(df: pd.DataFrame, figures: Iterable[str]) -> Dict[str, float]:
    """The worst value of each figure among the valid (unflagged, finite) runs of ``df``: the highest,
    or the lowest for a figure of ``HIGHER_IS_BETTER``; NaN when none is valid."""
    ok = df[~_flags(df)]
    out = {}
    for f in figures:
        x = ok[f].to_numpy(float) if f in ok else np.zeros(0)
        x = x[np.isfinite(x)]
        out[f] = (float(x.min()) if f in HIGHER_IS_BETTER else float(x.max())) if x.size else np.nan
    return out


def failure_aware_differences(df: pd.DataFrame, figures: Optional[Iterable[str]] = None,
                              baseline: Optional[str] = None, regions=OPERATING_REGIONS,
                              column: str = "wind_speed", by_fault: bool = True, weights=None,
                              n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Paired differences (controller - ``baseline``, same samples) per region (when the study spans
    more than one) and fault kind, that count failures instead of dropping them.

    For each figure, two figures side by side: ``mean_difference`` (95 % bootstrap interval
    ``ci_low``/``ci_high``) over the valid pairs, those where neither run was flagged, as
    ``paired_differences``, with ``n_dropped`` the pairs left out (``dropped_controller``/``dropped_baseline``:
    flagged on that side); and ``worst_mean_difference`` (``worst_ci_low``/``worst_ci_high``) over all
    pairs, where a flagged run counts as ``worst_value``, the worst value of that figure among the valid
    runs of the two controllers in that group (``worst_values``: the highest, or the lowest for
    ``HIGHER_IS_BETTER``; a pair with both flagged differs by 0). A controller that fails where the
    cases are hard looks better on the valid pairs it survives; the worst-value figure does not let it.
    ``share_better``: the share of valid pairs where the controller is better (lower, or higher for
    ``HIGHER_IS_BETTER``). ``weights`` (per sample, e.g. ``site_weights`` of the wind): site-weighted
    means (the bootstrap of the weighted differences). See ``failure_rate_differences`` for the rates."""
    baseline, others = _baseline_and_others(df, baseline)
    figs = _figures(df, figures)
    rng = np.random.default_rng(seed)
    spans = spans_regions(df, regions, column)
    rows = []
    for other in others:
        base, oth = _pairs(df, baseline, other)
        fb, fo = _flags(base), _flags(oth)
        w_all = None if weights is None else _sample_weights(weights, base.index)
        for region, kind, m in _pair_groups(base, regions, column, by_fault, spans):
            worst = worst_values(pd.concat([base[m], oth[m]]), figs)
            for f in figs:
                xb, xo = base[f].to_numpy(float)[m], oth[f].to_numpy(float)[m]
                sign = -1.0 if f in HIGHER_IS_BETTER else 1.0
                valid = ~(fb[m] | fo[m]) & np.isfinite(xb) & np.isfinite(xo)
                if not valid.any() and not np.isfinite(worst[f]):
                    continue
                wb = np.where(fb[m], worst[f], xb)
                wo = np.where(fo[m], worst[f], xo)
                usable = np.isfinite(wb) & np.isfinite(wo)
                d, dw = (xo - xb)[valid], (wo - wb)[usable]
                if w_all is None:
                    mean, lo, hi = bootstrap_mean(d, n_boot, rng)
                    wmean, wlo, whi = bootstrap_mean(dw, n_boot, rng)
                else:
                    w = w_all[m]
                    wv, wu = w[valid], w[usable]
                    mean, lo, hi = bootstrap_mean(d * wv * (len(d) / wv.sum()), n_boot, rng) if wv.sum() > 0 \
                        else (np.nan,) * 3
                    wmean, wlo, whi = bootstrap_mean(dw * wu * (len(dw) / wu.sum()), n_boot, rng) if wu.sum() > 0 \
                        else (np.nan,) * 3
                rows.append({"controller": other, "baseline": baseline, "region": region, "fault_kind": kind,
                             "figure": f, "n_pairs": int(m.sum()), "n_valid_pairs": int(valid.sum()),
                             "n_dropped": int(m.sum() - valid.sum()), "dropped_controller": int(fo[m].sum()),
                             "dropped_baseline": int(fb[m].sum()),
                             "mean_difference": mean, "ci_low": lo, "ci_high": hi,
                             "share_better": float(np.mean(sign * d < 0)) if d.size else np.nan,
                             "worst_value": worst[f], "worst_mean_difference": wmean,
                             "worst_ci_low": wlo, "worst_ci_high": whi})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------
#: Readable label and unit of each per-run figure (docs/MODEL.md section 6; DELs: jaxwind.loads).
FIGURE_INFO = {
    "C1": ("C1, mean |power error| / rated power", "-"),
    "C2": ("C2, RMS drivetrain torsion rate", "rad/s"),
    "C3": ("C3, max |power error|", "W"),
    "gen_speed_rms_error": ("RMS generator-speed error", "rad/s"),
    "max_overspeed": ("Max over-speed, fraction of rated", "-"),
    "min_speed_ratio": ("Min generator speed / rated", "-"),
    "pitch_travel_deg": ("Pitch travel", "deg"),
    "max_pitch_rate_deg_s": ("Max |pitch rate|", "deg/s"),
    "time_at_rate_limit_s": ("Time at the pitch-rate limit", "s"),
    "mean_power": ("Mean power", "W"),
    "del_shaft_torque": ("1 Hz DEL, low-speed shaft torque", "N m"),
    "del_tower_base_moment": ("1 Hz DEL, tower-base fore-aft moment", "N m"),
    "z_ultimate": ("Ultimate |Z|, last quarter of the window", "rad/s^2"),
    "z_bound_max_abs": ("Theoretical bound of |Z|", "rad/s^2"),
    "a_obs_max_abs": ("Max |a| observed", "-"),
    "xi_max_abs": ("Max |xi|", "-"),
    "a_hat_max_abs": ("Max |a_hat|", "-"),
}
#: Readable label and unit of the study inputs that the report plots against.
INPUT_INFO = {
    "wind_speed": ("Mean wind speed", "m/s"), "ti": ("Turbulence intensity", "-"),
    "turbulence": ("IEC turbulence class", "-"), "fault_onset_s": ("Fault onset", "s"),
    "fault_duration_s": ("Fault duration", "s"), "bias_deg": ("Pitch sensor bias", "deg"),
    "effectiveness": ("Actuator effectiveness", "-"), "wind_seed": ("Wind seed", "-"),
}
_SUFFIX_UNITS = (("_deg_s", "deg/s"), ("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_deg", "deg"), ("_hz", "Hz"),
                 ("_s", "s"), ("_m", "m"), ("_w", "W"))
#: Below this magnitude a table value prints as 0 (a Wilson limit at k = 0 computed as 2.8e-17, say).
ZERO_PRINT = 1e-12
#: Sobol indices from fewer base samples than this get a warning box (``jaxwind.sobol.indices``' own bound).
SOBOL_MIN_BASE_SAMPLES = 64


def describe_name(name: str, info=None):
    """``(label, unit)`` of a figure or input: from ``FIGURE_INFO``/``INPUT_INFO``, else from its name
    (``turbine.`` prefix, unit suffixes such as ``_s``, ``_deg``, ``_m_s``)."""
    table = {**FIGURE_INFO, **INPUT_INFO} if info is None else info
    if name in table:
        return table[name]
    base = name.split(".", 1)[1] if name.startswith("turbine.") else name
    unit = next((u for suf, u in _SUFFIX_UNITS if base.lower().endswith(suf)), "-")
    label = base.replace(".", " ").replace("_", " ")
    label = label[:1].upper() + label[1:]
    return ("Turbine parameter " + label if name.startswith("turbine.") else label), unit


def _labelled(name: str) -> str:
    label, unit = describe_name(name)
    return f"{label} ({unit})"


def _fmt(v) -> str:
    """A table cell: '' for missing, 0 for |v| < ZERO_PRINT, 4 significant digits otherwise."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not np.isfinite(v):
            return "" if np.isnan(v) else ("inf" if v > 0 else "-inf")
        if abs(v) < ZERO_PRINT:
            return "0"
        if v == int(v) and abs(v) < 1e6:
            return str(int(v))
        return format(v, ".4g")
    return str(v)


# header of a column: "Label (unit)"; "{u}" stands for the unit of the row's figure, named in the
# Figure column, so a table of mixed figures still says where its unit is
_FIG_UNIT = "unit of the figure"
_COLUMNS = {
    "controller": "Controller", "fault_kind": "Fault kind", "figure": "Figure", "baseline": "Baseline",
    "input": "Input", "output": "Output", "name": "Study", "randomised": "Randomised inputs",
    "controllers": "Controllers",
    "n": "Runs (n)", "n_flagged": "Flagged runs (n)", "flagged": "Flagged runs (n)", "exceed": "Exceeding (n)",
    "samples": "Samples (n)", "n_pairs": "Pairs (n)", "flagged_runs": "Flagged runs (n)",
    "base_samples": "Base samples N (n)",
    "share": "Share flagged (-)", "probability": "P(exceed) (-)", "share_inside": "Share inside the bound (-)",
    "share_better": "Share lower than the baseline (-)",
    "ratio_p50": "Ratio P50 (-)", "ratio_p95": "Ratio P95 (-)", "ratio_max": "Ratio max (-)",
    "threshold": f"Threshold ({_FIG_UNIT})", "mean": f"Mean ({_FIG_UNIT})", "std": f"Std ({_FIG_UNIT})",
    "mean_difference": f"Mean difference ({_FIG_UNIT})",
    "woehler": "Woehler m, shaft and tower (-)",
    "region": "Operating region (by mean wind)",
    "n_valid_pairs": "Valid pairs (n)", "n_dropped": "Dropped pairs (n)",
    "dropped_controller": "Dropped, controller flagged (n)", "dropped_baseline": "Dropped, baseline flagged (n)",
    "worst_value": f"Worst valid value ({_FIG_UNIT})",
    "worst_mean_difference": f"Mean difference, failure = worst value ({_FIG_UNIT})",
    "worst_ci_low": f"95 % CI low, failure = worst ({_FIG_UNIT})",
    "worst_ci_high": f"95 % CI high, failure = worst ({_FIG_UNIT})",
    "failed": "Failed runs (n)", "failed_baseline": "Baseline failed runs (n)",
    "rate": "Failure rate (-)", "rate_ci_low": "Failure rate 95 % CI low (-)",
    "rate_ci_high": "Failure rate 95 % CI high (-)", "rate_baseline": "Baseline failure rate (-)",
    "rate_baseline_ci_low": "Baseline failure rate 95 % CI low (-)",
    "rate_baseline_ci_high": "Baseline failure rate 95 % CI high (-)",
    "rate_difference": "Failure-rate difference (-)",
}
_PROBABILITY_CI = {"ci_low": "95 % CI low (-)", "ci_high": "95 % CI high (-)"}
_FIGURE_CI = {"ci_low": f"95 % CI low ({_FIG_UNIT})", "ci_high": f"95 % CI high ({_FIG_UNIT})"}


def _header(col: str, extra: Optional[dict] = None) -> str:
    extra = extra or {}
    if col in extra:
        return extra[col]
    if col.endswith(")") and "(" in col:  # already "Label (unit)"
        return col
    if col in _COLUMNS:
        return _COLUMNS[col]
    if col.startswith("p") and col[1:].isdigit():
        return f"P{col[1:]} ({_FIG_UNIT})"
    if col in _CAUSES.values():
        return f"{col} (n)"
    if col.split("_")[0] in ("S1", "ST", "S2"):  # Sobol indices and their intervals
        part = {"low": " 95 % CI low", "high": " 95 % CI high", "half": " CI half-width"}
        head, _, tail = col.partition("_")
        return f"{head}{part.get(tail, ' ' + tail)} (-)"
    return _labelled(col)


def _readable(df: pd.DataFrame) -> pd.DataFrame:
    """Figure and input names as readable labels with their unit."""
    out = df.copy()
    for col in ("figure", "input", "output"):
        if col in out:
            out[col] = [(_labelled(v) if isinstance(v, str) and ":" not in v and v != "diverged" else
                         ("Diverged (flagged run) (-)" if v == "diverged" else v)) for v in out[col]]
    return out


def _html_table(df: pd.DataFrame, headers: Optional[dict] = None) -> str:
    import html

    if df.empty:
        return "<p>(none)</p>"
    head = "".join(f"<th>{html.escape(_header(c, headers))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>"
                   for row in df.itertuples(index=False))
    return f"<div class='scroll'><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>"


def _md_table(df: pd.DataFrame, headers: Optional[dict] = None) -> str:
    if df.empty:
        return "_(none)_\n"
    cols = list(df.columns)
    lines = ["| " + " | ".join(_header(c, headers).replace("|", "\\|") for c in cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(_fmt(v).replace("|", "\\|") for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def exceedance_curve(values, flagged=None, z: float = 1.959963984540054):
    """The empirical exceedance curve ``P(X > x)`` at each distinct finite value ``x`` of ``values``
    with its 95 % Wilson band: ``(x, p, lo, hi, n)``. A flagged run (``flagged`` true, or a NaN value)
    exceeds every ``x``: a diverged run is a failure of the design."""
    v = np.asarray(values, dtype=float)
    bad = ~np.isfinite(v) if flagged is None else (np.asarray(flagged, bool) | ~np.isfinite(v))
    n = v.size
    good = np.sort(v[~bad])
    x = np.unique(good)
    k = (good.size - np.searchsorted(good, x, side="right") + bad.sum()).astype(float)
    lo, hi = wilson_interval(k, n, z) if n else (np.zeros(0), np.zeros(0))
    return x, (k / n if n else k), lo, hi, n


def panel_grid(plt, n: int, max_cols: int, panel_size):
    """A figure of ``n`` panels, at most ``max_cols`` per row, each ``panel_size`` (inches): the
    figure and its ``n`` axes in reading order (the spare ones hidden)."""
    ncol = max(1, min(max_cols, n))
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(panel_size[0] * ncol, panel_size[1] * nrow), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, list(axes.ravel()[:n])


def _figures_for_report(df: pd.DataFrame, randomised: List[str], thresholds: Dict[str, float]):
    """The report's figures as ``{key: (title, caption, png)}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    labels = list(dict.fromkeys(df["controller"]))
    kinds = sorted(set(df["fault_kind"]))
    flagged = df["flagged"].astype(bool) if "flagged" in df else pd.Series(False, index=df.index)
    ok = df[~flagged]

    def label(f):
        lab, unit = describe_name(f)
        return f"{lab} ({unit})"

    figs = [f for f in ("C1", "C2", "C3", "max_overspeed", "del_shaft_torque", "del_tower_base_moment") if f in df]
    if figs:
        fig, axes = panel_grid(plt, len(figs), 3, (4.2, 3.8))
        for ax, f in zip(axes, figs):
            data, names = [], []
            scale = 1e-3 if f.startswith("del_") else 1.0  # DELs in kN m
            for c in labels:
                for k in kinds:
                    data.append(scale * ok[(ok.controller == c) & (ok.fault_kind == k)][f].to_numpy(float))
                    names.append(f"{c}, {k}")
            ax.boxplot([d[np.isfinite(d)] if np.isfinite(d).any() else [np.nan] for d in data], showfliers=False)
            ax.set_xticks(range(1, len(names) + 1), names, rotation=90, fontsize=7)
            ax.set_ylabel(f"{describe_name(f)[0]} (kN m)" if scale != 1.0 else label(f), fontsize=8)
            ax.set_xlabel("controller, fault kind", fontsize=8)
        fig.tight_layout()
        out["distributions"] = ("Distributions per controller and fault kind",
                                "Boxes: quartiles; whiskers: 1.5 IQR; flagged runs left out.", _png(fig))

    def exceedance_figure(keys, scale=None, unit_override=None):
        fig, axes = panel_grid(plt, len(keys), 2, (5.2, 3.8))
        for ax, f in zip(axes, keys):
            floor = None
            for c in labels:
                g = df[df.controller == c]
                x, p, lo, hi, n = exceedance_curve(g[f].to_numpy(float), flagged[g.index].to_numpy())
                if n == 0 or x.size == 0:
                    continue
                floor = 1.0 / (10 * n) if floor is None else min(floor, 1.0 / (10 * n))
                xs = x * (scale or 1.0)
                line, = ax.step(xs, np.maximum(p, 1.0 / (10 * n)), where="post", label=c)
                ax.fill_between(xs, np.maximum(lo, 1.0 / (10 * n)), np.maximum(hi, 1.0 / (10 * n)), step="post",
                                alpha=0.2, color=line.get_color(), linewidth=0)
            if f in thresholds:
                ax.axvline(thresholds[f] * (scale or 1.0), color="k", ls="--", lw=0.8)
            ax.set_yscale("log")
            lab, unit = describe_name(f)
            ax.set_xlabel(f"{lab} ({unit_override or unit})", fontsize=8)
            ax.set_ylabel("P(exceed) (-)", fontsize=8)
            ax.legend(fontsize=7)
        fig.tight_layout()
        return _png(fig)

    ex_figs = [f for f in ("C3", "max_overspeed", "C1", "C2") if f in df]
    if ex_figs:
        out["exceedance"] = ("Exceedance curves",
                             "P(figure > x) per controller with its 95 % Wilson band (shaded); a flagged run "
                             "counts as an exceedance; dashed: the study's thresholds; P = 0 is drawn at 1/(10 n).",
                             exceedance_figure(ex_figs))
    del_figs = [f for f in ("del_shaft_torque", "del_tower_base_moment") if f in df and df[f].notna().any()]
    if del_figs:
        out["del_exceedance"] = ("DEL exceedance curves",
                                 "P(DEL > x) per controller with its 95 % Wilson band; a flagged run counts as an "
                                 "exceedance.", exceedance_figure(del_figs, scale=1e-3, unit_override="kN m"))
    numeric = [r for r in randomised if r in df and pd.api.types.is_numeric_dtype(df[r])]
    target = [f for f in ("C1", "C2", "C3", "max_overspeed") if f in df]
    if numeric and target:
        fig, axes = plt.subplots(len(target), len(numeric), figsize=(3.4 * len(numeric), 2.9 * len(target)),
                                 squeeze=False)
        for i, f in enumerate(target):
            for j, r in enumerate(numeric):
                ax = axes[i, j]
                for c in labels:
                    g = ok[ok.controller == c]
                    ax.scatter(g[r], g[f], s=4, alpha=0.5, label=c)
                ax.set_xlabel(label(r), fontsize=7)
                ax.set_ylabel(label(f), fontsize=7)
                ax.tick_params(labelsize=7)
        axes[0, 0].legend(fontsize=7, markerscale=3)
        fig.tight_layout()
        out["inputs"] = ("Figures against each randomised input",
                         "One point per run (flagged runs left out).", _png(fig))
    if "z_ultimate" in df and "z_bound_max_abs" in df:
        g = ok[ok["z_bound_max_abs"].notna() & (ok["z_bound_max_abs"] > 0)]
        if not g.empty:
            fig, ax = plt.subplots(figsize=(5.5, 3.6))
            for c in dict.fromkeys(g.controller):
                r = (g[g.controller == c]["z_ultimate"] / g[g.controller == c]["z_bound_max_abs"]).to_numpy(float)
                ax.hist(np.log10(r[r > 0]), bins=40, alpha=0.6, label=c)
            ax.axvline(0.0, color="k", lw=0.8)
            ax.set_xlabel("log10(empirical ultimate |Z| / theoretical bound) (-)", fontsize=8)
            ax.set_ylabel("runs (n)", fontsize=8)
            ax.legend(fontsize=7)
            fig.tight_layout()
            out["bounds"] = ("Ultimate bound of |Z|", "Right of the line: outside the proof's bound.", _png(fig))
    return out


def _short_summary(df: pd.DataFrame) -> pd.DataFrame:
    """One row per controller: runs, flagged share, the share failed by the failure endpoint (where the
    results have it), and the key figures' mean and 95th percentile."""
    rows = []
    flagged = df["flagged"].astype(bool) if "flagged" in df else pd.Series(False, index=df.index)
    for c in dict.fromkeys(df["controller"]):
        g = df[df.controller == c]
        fl = flagged[g.index]
        ok = g[~fl]
        row = {"controller": c, "n": len(g), "Flagged share (%)": 100.0 * fl.mean()}
        if "failed" in g:  # the failure endpoint (failure_endpoint): a flag, an over-speed, a speed held low
            row["Failed share, endpoint (%)"] = 100.0 * g["failed"].astype(bool).mean()
        for f, stat, scale, head in (("C1", "mean", 1.0, "C1 mean (-)"), ("C2", "mean", 1.0, "C2 mean (rad/s)"),
                                     ("C3", "p95", 1e-3, "C3 P95 (kW)"),
                                     ("max_overspeed", "p95", 100.0, "Over-speed P95 (% of rated)"),
                                     ("del_shaft_torque", "mean", 1e-3, "Shaft-torque DEL mean (kN m)"),
                                     ("del_tower_base_moment", "mean", 1e-3, "Tower-base DEL mean (kN m)")):
            if f not in df or not df[f].notna().any():
                continue
            x = ok[f].to_numpy(float)
            x = x[np.isfinite(x)]
            v = (np.mean(x) if stat == "mean" else np.percentile(x, 95)) if x.size else np.nan
            row[head] = v * scale
        rows.append(row)
    return pd.DataFrame(rows)


def _sobol_section(out: Path, extra_warnings: List[str]):
    """(table, figures, warnings) of a Sobol run written to ``out`` (``jaxwind sweep``), if any."""
    path = out / "sobol.csv"
    if not path.is_file():
        return pd.DataFrame(), {}, []
    table = pd.read_csv(path)
    notes = []
    wpath = out / "sobol_warnings.txt"
    if wpath.is_file():
        notes += [w.strip() for w in wpath.read_text().splitlines() if w.strip()]
    if "base_samples" in table and table["base_samples"].notna().any():
        n = int(table["base_samples"].dropna().iloc[0])
        if n < SOBOL_MIN_BASE_SAMPLES and not any("base_samples" in w or "N =" in w for w in notes + extra_warnings):
            notes.append(f"Sobol indices from base_samples N = {n} (< {SOBOL_MIN_BASE_SAMPLES}): the estimates and "
                         "their intervals are unreliable; rerun with a larger N (a power of 2).")
    figs = {}
    for name, title in (("sobol.png", "Sobol indices"), ("sobol_convergence.png", "Convergence of the Sobol indices")):
        if (out / name).is_file():
            figs[name.removesuffix(".png")] = (title, "First-order (S1) and total (ST) indices with 95 % intervals.",
                                               (out / name).read_bytes())
    cols = [c for c in ("controller", "output", "input", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high",
                        "base_samples", "flagged_runs") if c in table]
    return table[cols], figs, notes


_CSS = ("body{font-family:sans-serif;max-width:1400px;margin:auto;padding:0 1em;line-height:1.4}"
        "img{max-width:100%;height:auto;display:block}figure{margin:1em 0}figcaption{font-size:13px;color:#444}"
        ".scroll{overflow-x:auto;max-width:100%}table{border-collapse:collapse;font-size:12px}"
        "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}th{background:#f3f3f3}"
        ".warning{border:2px solid #c77700;background:#fff4e0;padding:0.5em 1em;margin:1em 0}"
        ".warning strong{color:#8a4b00}")


def read_results(out_dir) -> pd.DataFrame:
    """The ``results.parquet`` of a run folder, verified first (``read_results_checked``)."""
    return read_results_checked(out_dir)[0]


def read_results_checked(out_dir):
    """``(results, notes)``: a run folder's ``results.parquet`` checked against its study's
    fingerprint and the digest it was written with, rebuilt from the verified chunks when it does
    not match (``notes`` say so), or a ``ValueError`` naming the file (``study.runner.verified_results``)."""
    from .study.runner import verified_results

    return verified_results(out_dir)


def write_report(out_dir, warnings: Optional[List[str]] = None) -> Path:
    """Write ``report.md`` and a self-contained ``report.html`` (figures embedded, nothing loaded
    from the network) for the study in ``out_dir``: warnings first (``warnings``, and those of a Sobol
    run in the folder), a short summary per controller, the figures (distributions, exceedance and DEL
    exceedance curves with 95 % Wilson bands, figures against the randomised inputs, the proof's
    bound, Sobol indices), then the long tables. Every header and axis carries its unit. Paired
    comparisons count failures (``failure_rate_differences``, ``failure_aware_differences``: the valid
    pairs beside a failure counted as the worst value, the dropped pairs counted); when the study's
    mean winds span more than one operating region (``OPERATING_REGIONS``), the flags, key figures,
    exceedances and paired comparisons are also given per region."""
    import html

    out = Path(out_dir)
    if warnings is not None and (isinstance(warnings, str) or not all(isinstance(w, str) for w in warnings)):
        raise TypeError("write_report: warnings must be a list of strings")
    df, notes = read_results_checked(out)
    warnings = list(warnings or []) + notes
    import warnings as _warnings

    for note in notes:
        if "rebuilt" in note:  # the report is not of the file the user left there: say so at once too
            _warnings.warn(note, RuntimeWarning, stacklevel=2)
    meta = json.loads((out / "study.json").read_text()) if (out / "study.json").is_file() else {}
    thresholds = meta.get("thresholds", {})
    randomised = meta.get("randomised", [])
    summ = summarize(df)
    exc = exceedance(df, thresholds) if thresholds else pd.DataFrame()
    several = df["controller"].nunique() > 1
    pairs = paired_differences(df) if several else pd.DataFrame()
    aware = failure_aware_differences(df) if several else pd.DataFrame()
    rates = failure_rate_differences(df) if several else pd.DataFrame()
    bounds = bound_statistics(df)
    flags = flag_counts(df)
    regional = spans_regions(df)
    _io.write_text(out / "summary.csv", summ.to_csv(index=False))
    if not exc.empty:
        _io.write_text(out / "exceedance.csv", exc.to_csv(index=False))
    if not pairs.empty:
        _io.write_text(out / "paired_differences.csv", pairs.to_csv(index=False))
    if not aware.empty:
        _io.write_text(out / "paired_differences_failure_aware.csv", aware.to_csv(index=False))
        _io.write_text(out / "failure_rate_differences.csv", rates.to_csv(index=False))
    if regional:
        summ_region = summarize_by_region(df)
        exc_region = exceedance_by_region(df, thresholds) if thresholds else pd.DataFrame()
        flags_region = flag_counts_by_region(df)
        _io.write_text(out / "summary_by_region.csv", summ_region.to_csv(index=False))
        if not exc_region.empty:
            _io.write_text(out / "exceedance_by_region.csv", exc_region.to_csv(index=False))
    figs = _figures_for_report(df, randomised, thresholds)
    sobol_table, sobol_figs, sobol_notes = _sobol_section(out, warnings)
    figs.update(sobol_figs)
    warnings += [w for w in sobol_notes if w not in warnings]

    name = meta.get("name", out.name)
    main_figs = ["C1", "C2", "C3", "max_overspeed", "del_shaft_torque", "del_tower_base_moment", "z_ultimate"]
    short = summ[summ.fault_kind.eq("all") & summ.figure.isin(main_figs)]
    study = pd.DataFrame([{"name": name, "samples": meta.get("samples", df["sample"].nunique()),
                           "controllers": ", ".join(dict.fromkeys(df.controller)),
                           "randomised": ", ".join(_labelled(r) for r in randomised),
                           "woehler": f"{meta.get('woehler_shaft', '')}, {meta.get('woehler_tower', '')}"}])
    def only_all(t, col="fault_kind"):
        return t[t[col].eq("all")] if not t.empty else t

    def regions_only(t):
        return t[~t["region"].eq("all")] if not t.empty else t

    tables = [
        ("Study", study, None),
        ("Runs flagged (diverged or out of the valid range; share with 95 % Wilson interval, counts by cause)",
         flags, _PROBABILITY_CI),
    ]
    if regional:
        tables.append(("Runs flagged by operating region (mean wind; share with 95 % Wilson interval)",
                       regions_only(only_all(flags_region)), _PROBABILITY_CI))
    tables.append(("Key figures, all fault kinds", _readable(short), None))
    if regional:
        tables.append(("Key figures by operating region (mean wind), all fault kinds",
                       _readable(regions_only(only_all(summ_region))[lambda t: t.figure.isin(main_figs)]), None))
    tables.append(("Exceedance probabilities (95 % Wilson intervals; a flagged run counts as an exceedance)",
                   _readable(exc), _PROBABILITY_CI))
    if regional and not exc_region.empty:
        tables.append(("Exceedance probabilities by operating region (all fault kinds; a flagged run exceeds)",
                       _readable(regions_only(only_all(exc_region))), _PROBABILITY_CI))
    where = " and by operating region (mean wind)" if regional else ""
    tables += [
        (f"Failure rates against the first controller{where} (same samples; Wilson intervals of each rate, "
         "paired bootstrap interval of the difference)", only_all(rates), _PROBABILITY_CI),
        (f"Paired differences against the first controller{where} (same samples; 95 % bootstrap intervals): on the "
         "valid pairs (a pair with a flagged run dropped; the dropped pairs counted) and, beside it, on all pairs "
         "with a flagged run counted as the worst valid value of the figure; share lower: of the valid pairs",
         _readable(only_all(aware)), _FIGURE_CI),
        ("Ultimate bound of |Z|: empirical against theoretical", bounds, _PROBABILITY_CI),
        ("Sobol indices (95 % bootstrap intervals)", _readable(sobol_table), None),
        ("All statistics per controller and fault kind", _readable(summ), None),
    ]
    if sobol_table.empty:
        tables = [t for t in tables if not t[0].startswith("Sobol")]

    md = [f"# Monte Carlo report: {name}\n"]
    page = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{html.escape(str(name))}</title><style>{_CSS}</style></head><body>",
            f"<h1>Monte Carlo report: {html.escape(str(name))}</h1>"]
    if warnings:
        md += ["> **Warning**\n>"] + [f"> - {w}" for w in warnings] + [""]
        page.append("<div class='warning' role='alert'><strong>Warning</strong><ul>"
                    + "".join(f"<li>{html.escape(w)}</li>" for w in warnings) + "</ul></div>")
    summary = _short_summary(df)
    md += ["## Summary\n", _md_table(summary)]
    page += ["<h2>Summary</h2>", _html_table(summary)]
    md.append("## Figures\n")
    page.append("<h2>Figures</h2>")
    for key, (title, caption, png) in figs.items():
        (out / f"fig_{key}.png").write_bytes(png)
        md += [f"### {title}\n", f"![{title}](fig_{key}.png)\n", f"_{caption}_\n"]
        page.append(f"<figure><h3>{html.escape(title)}</h3><img src='data:image/png;base64,"
                    f"{base64.b64encode(png).decode()}' alt='{html.escape(title)}'/>"
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    md.append("## Tables\n")
    page.append("<h2>Tables</h2>")
    for title, table, headers in tables:
        md += [f"### {title}\n", _md_table(table, headers)]
        page += [f"<h3>{html.escape(title)}</h3>", _html_table(table, headers)]
    page.append("</body></html>")
    _io.write_text(out / "report.md", "\n".join(md))
    _io.write_text(out / "report.html", "\n".join(page))
    return out / "report.md"


# --------------------------------------------------------------------------------------------
# The failure endpoint, time to failure, and inference for small and paired data
# --------------------------------------------------------------------------------------------
def survival_curve(time_s, failed, times=None, confidence: float = 0.95) -> pd.DataFrame:
    """The Kaplan-Meier estimate of the share of runs that have not failed by each time of ``times``
    (default: the distinct failure times), with its pointwise interval (Greenwood's variance on the
    log-log scale; ``scipy.stats.ecdf``). ``time_s``: the time followed (the failure time, or the
    censoring time: the run's horizon); ``failed``: whether the run ended in a failure. Returns
    ``time_s, at_risk, survival, ci_low, ci_high, failed_share`` (= 1 - survival) with
    ``failed_share_low/high``. Without a failure the survival is 1 and its interval runs from the
    exact one-sided 95 % lower bound of a binomial with no event among those at risk to 1. Past the
    last run's follow-up (no run at risk) every column but ``time_s`` and ``at_risk`` is NaN."""
    from scipy import stats

    t = np.asarray(time_s, float)
    ev = np.asarray(failed, bool)
    if t.shape != ev.shape or t.ndim != 1 or t.size == 0:
        raise ValueError(f"time_s and failed must be 1-d arrays of the same non-zero length, got {t.shape} and {ev.shape}")
    if not np.all(np.isfinite(t) & (t >= 0)):
        raise ValueError("time_s must be finite and >= 0 (the failure or censoring time of each run)")
    grid = np.unique(t[ev]) if times is None else np.asarray(times, float)
    at_risk = np.array([(t >= g).sum() for g in grid], int)
    if not ev.any():
        n = np.maximum(at_risk, 1)
        low = (1 - confidence) ** (1.0 / n)  # P(no event in n) = 1 - alpha
        sf, lo, hi = np.ones(grid.shape), np.where(at_risk > 0, low, 0.0), np.ones(grid.shape)
    else:
        res = stats.ecdf(stats.CensoredData(uncensored=t[ev], right=t[~ev]))
        sf = res.sf.evaluate(grid)
        import warnings

        with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # undefined where the estimate is 0 or 1
            ci = res.sf.confidence_interval(confidence, method="log-log")
            lo, hi = ci.low.evaluate(grid), ci.high.evaluate(grid)
        # before the first failure the estimate is exactly 1 and its interval degenerate
        lo, hi = np.where(np.isfinite(lo), lo, sf), np.where(np.isfinite(hi), hi, sf)
    # past the last run's follow-up (nobody at risk) the estimate is undefined, not the last value
    beyond = (at_risk == 0) & (grid > (t.max() if t.size else 0.0))
    sf, lo, hi = (np.where(beyond, np.nan, x) for x in (sf, lo, hi))
    return pd.DataFrame({"time_s": grid, "at_risk": at_risk, "survival": sf, "ci_low": lo, "ci_high": hi,
                         "failed_share": 1 - sf, "failed_share_low": 1 - hi, "failed_share_high": 1 - lo})


def survival_table(df: pd.DataFrame, times, regions=OPERATING_REGIONS, column: str = "wind_speed",
                   confidence: float = 0.95) -> pd.DataFrame:
    """The share failed (``failure_endpoint``'s ``failed`` and ``observed_s``) by each of ``times`` (s)
    per controller and operating region (and ``"all"``), Kaplan-Meier with intervals
    (``survival_curve``): ``controller, region, time_s, n, failed_by_time, at_risk, failed_share,
    failed_share_low, failed_share_high``. Runs of different horizons pool correctly: a run stops
    counting at its horizon (censored)."""
    if "observed_s" not in df:
        raise ValueError("survival_table needs the endpoint's columns: call failure_endpoint(df, duration_s) first")
    rows = []
    reg = operating_region(df[column].to_numpy(float), regions) if column in df else np.full(len(df), "all", object)
    for ctrl in dict.fromkeys(df["controller"]):
        sel = (df["controller"] == ctrl).to_numpy()
        for r in ["all"] + [x[0] for x in regions if x[0] in set(reg[sel])]:
            m = sel & ((reg == r) if r != "all" else True)
            g = df[m]
            km = survival_curve(g["observed_s"].to_numpy(float), g["failed"].to_numpy(bool), times, confidence)
            for _, k in km.iterrows():
                rows.append({"controller": ctrl, "region": r, "time_s": k.time_s, "n": int(m.sum()),
                             "failed_by_time": int(((g["observed_s"] <= k.time_s) & g["failed"]).sum()),
                             "at_risk": int(k.at_risk), "failed_share": k.failed_share,
                             "failed_share_low": k.failed_share_low, "failed_share_high": k.failed_share_high})
    return pd.DataFrame(rows)


def paired_failure_test(failed_a, failed_b, confidence: float = 0.95) -> dict:
    """Exact McNemar test of two paired failure indicators (run ``i`` of ``a`` and of ``b`` on the
    same sample): ``n_pairs``, ``both``, ``a_only``, ``b_only`` (the discordant pairs),
    ``difference`` = rate(a) - rate(b) = (a_only - b_only)/n, its conditional exact interval
    (Clopper-Pearson of ``a_only/(a_only + b_only)``, mapped to the difference, so that it excludes 0
    exactly where the two-sided exact test rejects at ``1 - confidence``), and ``p_exact``: the
    two-sided exact binomial p-value of the discordant pairs (1 when there is none)."""
    from scipy import stats

    a = np.asarray(failed_a, bool)
    b = np.asarray(failed_b, bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"failed_a and failed_b must be 1-d arrays of one length (paired), got {a.shape} and {b.shape}")
    n = a.size
    ao, bo = int(np.sum(a & ~b)), int(np.sum(b & ~a))
    m = ao + bo
    out = {"n_pairs": n, "both": int(np.sum(a & b)), "a_only": ao, "b_only": bo,
           "difference": (ao - bo) / n if n else np.nan}
    if m == 0:
        out.update(ci_low=0.0, ci_high=0.0, p_exact=1.0)
        return out
    test = stats.binomtest(ao, m, 0.5)
    ci = test.proportion_ci(confidence, method="exact")
    out.update(ci_low=(2 * ci.low - 1) * m / n, ci_high=(2 * ci.high - 1) * m / n, p_exact=float(test.pvalue))
    return out


def cluster_bootstrap_mean(values, clusters, n_boot: int = 2000, seed: int = 0, confidence: float = 0.95) -> tuple:
    """The mean of ``values`` and its percentile-bootstrap interval resampling whole ``clusters``
    (e.g. the plant of each run, where plants repeat over winds): ``(mean, low, high, n_clusters)``.
    Non-finite values are left out."""
    v = np.asarray(values, float)
    c = np.asarray(clusters)
    ok = np.isfinite(v)
    v, c = v[ok], c[ok]
    if v.size == 0:
        return np.nan, np.nan, np.nan, 0
    keys, inv = np.unique(c, return_inverse=True)
    sums = np.bincount(inv, weights=v, minlength=keys.size)
    counts = np.bincount(inv, minlength=keys.size).astype(float)
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, keys.size, size=(n_boot, keys.size))
    boots = sums[pick].sum(axis=1) / counts[pick].sum(axis=1)
    a = (1 - confidence) / 2
    return float(v.mean()), float(np.quantile(boots, a)), float(np.quantile(boots, 1 - a)), int(keys.size)


def small_sample_interval(values, method: str = "t", confidence: float = 0.95, seed: int = 0) -> tuple:
    """The mean of ``values`` and an interval fit for a few values (n <= 10, where a percentile
    bootstrap undercovers): ``method="t"`` (Student's t) or ``"bca"`` (bias-corrected and accelerated
    bootstrap, ``scipy.stats.bootstrap``); ``(mean, low, high)``. Non-finite values are left out."""
    from scipy import stats

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if method not in ("t", "bca"):
        raise ValueError(f"method must be 't' or 'bca', got {method!r}")
    if v.size < 2:
        return (float(v.mean()) if v.size else np.nan), np.nan, np.nan
    if method == "t":
        half = stats.t.ppf(0.5 + confidence / 2, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
        return float(v.mean()), float(v.mean() - half), float(v.mean() + half)
    if np.all(v == v[0]):
        return float(v[0]), float(v[0]), float(v[0])
    res = stats.bootstrap((v,), np.mean, confidence_level=confidence, method="BCa", n_resamples=9999,
                          random_state=np.random.default_rng(seed))
    return float(v.mean()), float(res.confidence_interval.low), float(res.confidence_interval.high)
