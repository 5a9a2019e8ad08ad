"""Statistics and reports of a Monte Carlo study (``results.parquet``).

- ``summarize``: mean, standard deviation and percentiles per controller and fault kind;
- ``exceedance``: probability that a figure exceeds a threshold, with Wilson score intervals;
- ``paired_differences``: per-sample differences between controllers (common random numbers) with
  percentile-bootstrap intervals;
- ``bound_statistics``: the empirical ultimate bound of |Z| against the theoretical one;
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
    labels = list(dict.fromkeys(df["controller"]))
    baseline = labels[0] if baseline is None else baseline
    if baseline not in labels:
        raise ValueError(f"baseline {baseline!r} is not among the controllers {labels}")
    rng = np.random.default_rng(seed)
    base = df[df["controller"] == baseline].set_index("sample")
    rows = []
    for other in labels:
        if other == baseline:
            continue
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
# Report
# --------------------------------------------------------------------------------------------
def _md_table(df: pd.DataFrame, floatfmt: str = ".4g") -> str:
    if df.empty:
        return "_(none)_\n"
    cols = list(df.columns)

    def fmt(v):
        if isinstance(v, (float, np.floating)):
            return "" if not np.isfinite(v) else format(float(v), floatfmt)
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _figures_for_report(df: pd.DataFrame, randomised: List[str], thresholds: Dict[str, float]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    labels = list(dict.fromkeys(df["controller"]))
    kinds = sorted(set(df["fault_kind"]))
    figs = [f for f in ("C1", "C2", "C3", "max_overspeed", "del_shaft_torque", "del_tower_base_moment")
            if f in df]
    ok = df[~df["flagged"].astype(bool)]
    # distributions per controller and fault kind
    fig, axes = plt.subplots(1, len(figs), figsize=(3.2 * len(figs), 3.6), squeeze=False)
    for ax, f in zip(axes[0], figs):
        data, names = [], []
        for c in labels:
            for k in kinds:
                data.append(ok[(ok.controller == c) & (ok.fault_kind == k)][f].to_numpy(float))
                names.append(f"{c}\n{k}")
        ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=90, fontsize=7)
        ax.set_title(f, fontsize=9)
    fig.suptitle("Distributions per controller and fault kind (flagged runs left out)")
    out["distributions"] = _png(fig)
    # exceedance curves
    ex_figs = [f for f in ("C3", "max_overspeed", "C1", "C2") if f in df]
    fig, axes = plt.subplots(1, len(ex_figs), figsize=(4 * len(ex_figs), 3.4), squeeze=False)
    for ax, f in zip(axes[0], ex_figs):
        for c in labels:
            x = np.sort(df[df.controller == c][f].to_numpy(float))
            p = 1.0 - np.arange(1, len(x) + 1) / len(x)
            ax.step(x, np.maximum(p, 1.0 / (10 * len(x))), where="post", label=c)
        if f in thresholds:
            ax.axvline(thresholds[f], color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel(f)
        ax.set_ylabel("P(exceed)")
        ax.legend(fontsize=7)
    fig.suptitle("Exceedance curves (dashed: the study's thresholds)")
    out["exceedance"] = _png(fig)
    # figures against each randomised input
    numeric = [r for r in randomised if r in df and pd.api.types.is_numeric_dtype(df[r])]
    if numeric:
        target = [f for f in ("C1", "C3") if f in df]
        fig, axes = plt.subplots(len(target), len(numeric), figsize=(3.2 * len(numeric), 2.8 * len(target)),
                                 squeeze=False)
        for i, f in enumerate(target):
            for j, r in enumerate(numeric):
                ax = axes[i, j]
                for c in labels:
                    g = ok[ok.controller == c]
                    ax.scatter(g[r], g[f], s=3, alpha=0.5, label=c)
                ax.set_xlabel(r, fontsize=8)
                ax.set_ylabel(f, fontsize=8)
        axes[0, 0].legend(fontsize=7, markerscale=3)
        fig.suptitle("Figures against each randomised input")
        out["inputs"] = _png(fig)
    if "z_ultimate" in df and "z_bound_max_abs" in df:
        g = ok[ok["z_bound_max_abs"].notna() & (ok["z_bound_max_abs"] > 0)]
        if not g.empty:
            fig, ax = plt.subplots(figsize=(5, 3.4))
            for c in dict.fromkeys(g.controller):
                r = (g[g.controller == c]["z_ultimate"] / g[g.controller == c]["z_bound_max_abs"]).to_numpy(float)
                ax.hist(np.log10(r[r > 0]), bins=40, alpha=0.6, label=c)
            ax.axvline(0.0, color="k", lw=0.8)
            ax.set_xlabel("log10(empirical ultimate bound of |Z| / theoretical bound)")
            ax.set_ylabel("runs")
            ax.legend(fontsize=7)
            out["bounds"] = _png(fig)
    return out


def write_report(out_dir) -> Path:
    """Write ``report.md`` and a self-contained ``report.html`` for the study in ``out_dir``."""
    out = Path(out_dir)
    res = out / "results.parquet"
    if not res.is_file():
        raise ValueError(f"{res} does not exist: run `jaxwind mc STUDY.toml --out {out}` (to completion) first")
    df = pd.read_parquet(res)
    meta = json.loads((out / "study.json").read_text()) if (out / "study.json").is_file() else {}
    thresholds = meta.get("thresholds", {})
    randomised = meta.get("randomised", [])
    summ = summarize(df)
    exc = exceedance(df, thresholds) if thresholds else pd.DataFrame()
    pairs = paired_differences(df) if df["controller"].nunique() > 1 else pd.DataFrame()
    bounds = bound_statistics(df)
    flags = flag_counts(df)
    summ.to_csv(out / "summary.csv", index=False)
    if not exc.empty:
        exc.to_csv(out / "exceedance.csv", index=False)
    if not pairs.empty:
        pairs.to_csv(out / "paired_differences.csv", index=False)
    figs = _figures_for_report(df, randomised, thresholds)

    main_figs = ["C1", "C2", "C3", "max_overspeed", "del_shaft_torque", "del_tower_base_moment", "z_ultimate"]
    short = summ[summ.fault_kind.eq("all") & summ.figure.isin(main_figs)]
    sections = [
        ("Study", pd.DataFrame([{"name": meta.get("name", out.name), "samples": meta.get("samples", df["sample"].nunique()),
                                 "controllers": ", ".join(dict.fromkeys(df.controller)),
                                 "randomised": ", ".join(randomised),
                                 "Woehler m (shaft, tower)": f"{meta.get('woehler_shaft', '')}, {meta.get('woehler_tower', '')}"}])),
        ("Runs flagged (diverged or out of the valid range; share with 95 % Wilson interval, counts by cause)", flags),
        ("Key figures, all fault kinds", short),
        ("Exceedance probabilities (95 % Wilson intervals; a flagged run counts as an exceedance)", exc),
        ("Paired differences against the first controller (same samples; 95 % bootstrap intervals; "
         "share_better = share of samples where the controller is lower)", pairs[pairs.fault_kind.eq("all")] if not pairs.empty else pairs),
        ("Ultimate bound of |Z|: empirical against theoretical", bounds),
        ("All statistics per controller and fault kind", summ),
    ]
    md = [f"# Monte Carlo report: {meta.get('name', out.name)}\n"]
    html = [f"<html><head><meta charset='utf-8'><title>{meta.get('name', out.name)}</title>"
            "<style>body{font-family:sans-serif;max-width:1400px;margin:auto}table{border-collapse:collapse;"
            "font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}</style></head><body>",
            f"<h1>Monte Carlo report: {meta.get('name', out.name)}</h1>"]
    for title, table in sections:
        md += [f"## {title}\n", _md_table(table)]
        html += [f"<h2>{title}</h2>", table.to_html(index=False, float_format=lambda v: f"{v:.4g}") if not table.empty
                 else "<p>(none)</p>"]
    for name, png in figs.items():
        (out / f"fig_{name}.png").write_bytes(png)
        md.append(f"![{name}](fig_{name}.png)\n")
        html.append(f"<h2>{name}</h2><img src='data:image/png;base64,{base64.b64encode(png).decode()}'/>")
    html.append("</body></html>")
    (out / "report.md").write_text("\n".join(md))
    (out / "report.html").write_text("\n".join(html))
    return out / "report.md"
