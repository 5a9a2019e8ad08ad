"""Stored study results agree with their own per-run tables (a summary that a referee re-derives
from ``runs.parquet`` must come out as stored)."""

from __future__ import annotations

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
