"""The 10,000-turbine study on the credible baseline, with the adaptive law's failure modes mapped.

    python studies/mc_10k.py --out runs/mc_10k               # runs (or resumes) studies/mc_10k.toml
    python studies/mc_10k.py --out runs/mc_10k --tables-only  # the tables of a finished run

The turbines of a chunk are sharded over one JAX CPU device per core (``--devices``, README
"Scaling out"); the rows do not depend on it.

``studies/mc_10k.toml``: 10,000 sampled turbines x 4 controllers (the baseline IBC, the MFO-PID, the
adaptive PID in the paper's form and in its best variant of ``studies/design_defaults.py``), 1,400 s
each, float32, mean wind uniform from 4 to 25 m/s (cut-in 3.36 m/s to cut-out), IEC class A, B or
C rotor-effective turbulence, the paper's fault set randomised (which dynamic change, its onset and
duration, a bias and an effectiveness loss), the adaptive controllers' ``lam`` log-uniform in
[0.25, 2]; DELs from 10 Hz load histories. Every controller sees the same samples (common random
numbers).

Writes into ``--tables`` (default ``studies/results/mc_10k``): ``summary.md`` and CSVs of the flag
rates (Wilson intervals) by controller, cause, mean-wind bin, fault kind and ``lam`` bin; the paired
differences against the IBC (bootstrap intervals, on the pairs where both stayed valid); the share
of runs inside the proof's ultimate bound; and the adaptive controllers' drift margins.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from jaxwind import analysis
from jaxwind import study as st

from _common import markdown_table

HERE = Path(__file__).resolve().parent
WIND_BINS = (4, 7, 10, 13, 16, 19, 22, 25)
LAM_BINS = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0)


def tables(results: Path, dest: Path, wall: float | None):
    df = pd.read_parquet(results)
    dest.mkdir(parents=True, exist_ok=True)
    labels = list(dict.fromkeys(df.controller))
    df["controller"] = pd.Categorical(df.controller, labels, ordered=True)
    df["all"] = "all"
    kinds = [k for k in ("none", "PW", "HL", "HAC") if k in set(df.fault_kind)]
    df["fault_kind"] = pd.Categorical(df.fault_kind, kinds + sorted(set(df.fault_kind) - set(kinds)), ordered=True)
    df["mean wind (m/s)"] = pd.cut(df.wind_speed, WIND_BINS, include_lowest=True)
    adaptive = df[df.lam.notna() & df.controller.astype(str).str.startswith("adaptive")].copy()
    adaptive["lam bin"] = pd.cut(adaptive.lam, LAM_BINS, include_lowest=True)
    t = {
        "by controller": analysis.flag_counts(df, "all"),
        "by mean wind": analysis.flag_counts(df, "mean wind (m/s)"),
        "by fault kind": analysis.flag_counts(df, "fault_kind"),
        "adaptive controllers by lam": analysis.flag_counts(adaptive, "lam bin"),
    }
    df["controller"] = df.controller.astype(str)
    df["fault_kind"] = df.fault_kind.astype(str)
    pairs = analysis.paired_differences(df, ["C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed",
                                             "time_at_rate_limit_s", "del_shaft_torque", "del_tower_base_moment"],
                                        baseline="ibc")
    t["paired differences against the IBC (valid pairs; 95 % bootstrap intervals)"] = pairs[pairs.fault_kind == "all"]
    t["inside the proof's ultimate bound"] = analysis.bound_statistics(df)
    margins = []
    for ctrl, g in adaptive.groupby("controller", observed=True):
        m = g.xi_drift_margin_s.to_numpy(float) / 3600.0
        ok = ~g.flagged.to_numpy(bool)
        finite = m[ok & np.isfinite(m)]
        margins.append({"controller": ctrl, "valid runs": int(ok.sum()),
                        "margin infinite (xi did not grow)": int(np.sum(ok & np.isinf(m))),
                        "margin p5 (h)": np.percentile(finite, 5) if finite.size else np.nan,
                        "margin p50 (h)": np.percentile(finite, 50) if finite.size else np.nan,
                        "share of valid runs under 24 h": float(np.mean(m[ok] < 24.0)) if ok.any() else np.nan})
    t["drift margins of the adaptive controllers (valid runs)"] = pd.DataFrame(margins)
    lines = ["# The 10,000-turbine study on the credible baseline", ""]
    if wall is not None:
        lines += [f"`python studies/mc_10k.py` (the study `studies/mc_10k.toml`): {wall:.0f} s on the 2-core machine.", ""]
    lines += [f"{df['sample'].nunique():,} samples x {len(labels)} controllers ({', '.join(labels)}), "
              f"{len(df):,} runs. A flagged run has no criteria; the paired differences use the pairs where both "
              "stayed valid.", ""]
    for name, tab in t.items():
        lines += [f"## {name[0].upper() + name[1:]}", "", markdown_table(tab, ".4g"), ""]
        tab.to_csv(dest / (name.split(" (")[0].replace(" ", "_").replace("'", "") + ".csv"), index=False)
    (dest / "summary.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/mc_10k"), help="study folder (resumable)")
    ap.add_argument("--tables", type=Path, default=HERE / "results" / "mc_10k", help="where the tables go")
    ap.add_argument("--study", type=Path, default=HERE / "mc_10k.toml")
    ap.add_argument("--tables-only", action="store_true", help="only the tables of a finished run")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to shard each chunk over (default: one per core)")
    args = ap.parse_args(argv)
    if args.devices > 1 and not args.tables_only:
        import jaxwind

        jaxwind.use_cpu_devices(args.devices)
    wall = None
    if not args.tables_only:
        t0 = time.time()
        path = st.run_study(st.load_study(args.study), args.out, progress=True)
        wall = time.time() - t0
        print(f"study done in {wall:.0f} s: {path}")
    tables(args.out / "results.parquet", args.tables, wall)


if __name__ == "__main__":
    main()
