"""IEC DLC 1.2: bins x seeds through the chunk runner, per-bin rows and the lifetime aggregation."""

import numpy as np
import pandas as pd
import pytest

from jaxwind import loads
from jaxwind import study as st
from jaxwind.cli import main
from jaxwind.study.dlc import SEED_STRIDE, bin_weights, dlc_table, lifetime_intervals, paired_differences, run_dlc

STUDY = """
[study]
name = "dlc"
samples = 1
chunk_size = 6
duration_s = 30
eval_start_s = 10
[[controllers]]
kind = "ibc"
[dlc]
wind_speeds = [8.0, 14.0, 20.0]
seeds = 2
turbulence = "B"
turbine_class = "II"
[loads]
sample_s = 0.05
"""


def test_a_dlc_run_gives_per_bin_rows_and_the_hand_computed_lifetime_del(tmp_path):
    f = tmp_path / "s.toml"
    # the IBC twice under two labels: the same seeds, so the paired differences are exactly zero
    f.write_text(STUDY.replace('kind = "ibc"', 'kind = "ibc"\n[[controllers]]\nkind = "ibc"\nlabel = "twin"'))
    s = st.load_study(f)
    t = dlc_table(s)
    assert len(t) == 6 and list(t.wind_speed) == [8, 8, 14, 14, 20, 20] and t.wind_seed.nunique() == 6
    res = run_dlc(s, tmp_path / "o", progress=False)
    paired = pd.read_csv(tmp_path / "o" / "dlc_paired.csv")
    assert set(paired.controller) == {"twin"} and set(paired.reference) == {"ibc"} and len(paired) == 5
    assert (paired[["difference", "difference_low", "difference_high"]].to_numpy() == 0).all()
    life_both = pd.read_csv(tmp_path / "o" / "dlc_lifetime.csv")
    for fig in ("aep_mwh", "del_tower_base_moment_life_1hz", "del_shaft_torque_life_1e7"):
        assert (life_both[f"{fig}_low"] <= life_both[fig]).all() and (life_both[fig] <= life_both[f"{fig}_high"]).all()
        assert (life_both[f"{fig}_high"] > life_both[f"{fig}_low"]).all()
    res = res._replace(bins=res.bins[res.bins.controller == "ibc"].reset_index(drop=True),
                       lifetime=res.lifetime[res.lifetime.controller == "ibc"].reset_index(drop=True),
                       runs=res.runs[res.runs.controller == "ibc"])
    assert len(res.bins) == 3 and list(res.bins.seeds) == [2, 2, 2] and not res.bins.flagged.any()
    runs = res.runs
    # the seeds of a bin: (mean DEL^m)^(1/m); the bins: Rayleigh weights of class II (Vave 8.5 m/s)
    a = 8.5 * 2 / np.sqrt(np.pi)
    edges = np.array([5.0, 11.0, 17.0, 23.0])
    w = np.exp(-(edges[:-1] / a) ** 2) - np.exp(-(edges[1:] / a) ** 2)
    np.testing.assert_allclose(bin_weights(s.dlc), w, rtol=1e-12)
    m = s.woehler_tower
    per_bin = runs.groupby("dlc_bin").del_tower_base_moment.apply(lambda x: np.mean(x ** m) ** (1 / m)).to_numpy()
    np.testing.assert_allclose(res.bins.del_tower_base_moment, per_bin, rtol=1e-12)
    hand = np.sum(w * per_bin ** m) ** (1 / m)
    life = res.lifetime.iloc[0]
    np.testing.assert_allclose(life.del_tower_base_moment_life_1hz, hand, rtol=1e-12)
    n_life = 20 * loads.SECONDS_PER_YEAR
    np.testing.assert_allclose(life.del_tower_base_moment_life_1e7, hand * (n_life / 1e7) ** (1 / m), rtol=1e-12)
    np.testing.assert_allclose(life.aep_mwh, 8760 * np.sum(w * res.bins.mean_power_w) / 1e6, rtol=1e-9)
    # the power curve: below rated the power grows with the wind, above it holds rated
    p = res.bins.mean_power_w.to_numpy()
    assert p[0] < 0.6 * 4.8e6 and abs(p[2] / 4.8e6 - 1) < 0.03
    assert (tmp_path / "o" / "dlc.png").stat().st_size > 5000
    # the command line reads the same folder back (nothing left to run)
    assert main(["dlc", str(f), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    bins = pd.read_csv(tmp_path / "o" / "dlc_bins.csv")
    pd.testing.assert_frame_equal(bins[bins.controller == "ibc"].reset_index(drop=True), res.bins, check_dtype=False)


@pytest.mark.parametrize("patch, match", [
    (("seeds = 2", "seeds = 0"), "dlc.seeds must be an integer in"),
    (("wind_speeds = [8.0, 14.0, 20.0]", "wind_speeds = [14.0, 8.0]"), "at least 2 increasing numbers"),
    (("turbine_class = \"II\"", "turbine_class = \"IV\""), "dlc.turbine_class must be"),
    (("seeds = 2", "seeds = 2\nmean_wind_speed = 7.0"), "both set the wind distribution"),
    (("seeds = 2", "seeds = [2, 3]"), "one integer in \\[1, 1000\\] per bin \\(3 bins\\)"),
    (("seeds = 2", "seeds = 2.5"), "dlc.seeds must be an integer in"),
    (("seeds = 2", 'seeds = 2\nbin_seeds = {"9" = 4}'), "dlc.bin_seeds.9 is not a bin centre"),
    (("seeds = 2", 'seeds = 2\nbin_seeds = {"14" = 0}'), "dlc.bin_seeds.14 must be an integer in"),
    (("seeds = 2", 'seeds = [2, 2, 2]\nbin_seeds = {"14" = 4}'), "not both"),
    (("seeds = 2", "seeds = 2\nbootstrap = 5"), "dlc.bootstrap must be an integer in"),
])
def test_bad_dlc_tables_name_the_key(tmp_path, patch, match):
    f = tmp_path / "s.toml"
    f.write_text(STUDY.replace(*patch))
    with pytest.raises(ValueError, match=match):
        st.load_study(f)


def test_per_bin_seed_counts_keep_the_earlier_seeds(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(STUDY.replace("seeds = 2", 'seeds = 2\nbin_seeds = {"14" = 5}'))
    s = st.load_study(f)
    assert s.dlc.seed_counts() == (2, 5, 2)
    t = dlc_table(s)
    assert list(t.groupby("dlc_bin").size()) == [2, 5, 2] and list(t["sample"]) == list(range(9))
    # seed j of bin b is b*SEED_STRIDE + j: the 2-seed design's seeds are the first of the 5-seed one
    assert list(t.wind_seed[t.dlc_bin == 1]) == [SEED_STRIDE + j for j in range(5)]
    f.write_text(STUDY.replace("seeds = 2", "seeds = [3, 1, 2]"))
    assert st.load_study(f).dlc.seed_counts() == (3, 1, 2)


def _synthetic_runs(study, seeds, labels=("a",), scale=None, seed=0):
    """Per-seed rows of a DLC (no simulation): log-normal DELs and a power per bin."""
    rng = np.random.default_rng(seed)
    rows = []
    for b, v in enumerate(study.dlc.wind_speeds):
        for j in range(seeds):
            base = dict(dlc_bin=b, dlc_seed=j, wind_speed=v, flagged=False,
                        mean_power=min(4.8e6, 5e3 * v ** 3) * (1 + 0.05 * rng.standard_normal()),
                        del_shaft_torque=3e5 * v / 10 * rng.lognormal(0, 0.3),
                        del_tower_base_moment=1e7 * rng.lognormal(0, 0.5))
            for k, label in enumerate(labels):
                r = dict(base, controller=label)
                if scale is not None:
                    for c in ("mean_power", "del_shaft_torque", "del_tower_base_moment"):
                        r[c] *= scale[k]
                rows.append(r)
    return pd.DataFrame(rows)


def _study(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(STUDY)
    return st.load_study(f)


FIGS = ("aep_mwh", "del_shaft_torque_life_1hz", "del_shaft_torque_life_1e7", "del_tower_base_moment_life_1hz",
        "del_tower_base_moment_life_1e7")


def _point(study, runs, label, fig):
    """The lifetime figures computed independently: loads.lifetime_del / annual_energy_kwh of the bins."""
    g = runs[runs.controller == label]
    w = bin_weights(study.dlc)
    if fig == "aep_mwh":
        return loads.annual_energy_kwh(g.groupby("dlc_bin").mean_power.mean(), w) / 1e3
    col = fig.rsplit("_life", 1)[0]
    m = study.woehler_shaft if "shaft" in col else study.woehler_tower
    per_bin = g.groupby("dlc_bin")[col].apply(lambda x: np.mean(x ** m) ** (1 / m))
    kw = {"n_eq_life": 1e7} if fig.endswith("1e7") else {}
    return loads.lifetime_del(per_bin, w, m, **kw)


def test_the_seed_interval_covers_the_point_estimate_and_shrinks_with_more_seeds(tmp_path):
    s = _study(tmp_path)
    runs24 = _synthetic_runs(s, 24)
    runs6 = runs24[runs24.dlc_seed < 6]  # the same first six seeds of each bin
    widths = {}
    for n, runs in ((6, runs6), (24, runs24)):
        iv = lifetime_intervals(s, runs, n_boot=2000, seed=1).iloc[0]
        for fig in FIGS:
            point = _point(s, runs, "a", fig)
            assert iv[f"{fig}_low"] < point < iv[f"{fig}_high"], (n, fig)
            widths[n, fig] = (iv[f"{fig}_high"] - iv[f"{fig}_low"]) / point
    for fig in FIGS:  # about 1/sqrt(4) = 0.5 of the width with four times the seeds
        assert widths[24, fig] < 0.75 * widths[6, fig], fig
    # the same number of replicates and seed: the same interval (a pure function of its inputs)
    pd.testing.assert_frame_equal(lifetime_intervals(s, runs6, n_boot=500, seed=3),
                                  lifetime_intervals(s, runs6, n_boot=500, seed=3))


def test_paired_differences_are_paired(tmp_path):
    s = _study(tmp_path)
    # a controller against itself: exactly zero, interval included
    runs = _synthetic_runs(s, 6, labels=("a", "b"))
    same = paired_differences(s, runs[runs.controller == "a"], reference="a", n_boot=500)
    assert len(same) == len(FIGS) and (same[["difference", "difference_low", "difference_high", "relative",
                                             "relative_low", "relative_high"]].to_numpy() == 0).all()
    # b = a exactly: identical rows under another label, also zero
    twin = paired_differences(s, runs, reference="a", n_boot=500)
    assert (twin.difference == 0).all() and (twin.difference_high - twin.difference_low == 0).all()
    # b = 1.1 a seed by seed: every lifetime figure 10 % higher, with no spread (paired, not pooled)
    runs = _synthetic_runs(s, 6, labels=("a", "b"), scale=(1.0, 1.1))
    d = paired_differences(s, runs, n_boot=500).set_index("figure")
    np.testing.assert_allclose(d.relative, 0.1, rtol=1e-9)
    np.testing.assert_allclose(d.relative_low, 0.1, rtol=1e-9)
    np.testing.assert_allclose(d.relative_high, 0.1, rtol=1e-9)
    for fig in FIGS:
        np.testing.assert_allclose(d.loc[fig, "value"], _point(s, runs, "b", fig), rtol=1e-9)
        np.testing.assert_allclose(d.loc[fig, "reference_value"], _point(s, runs, "a", fig), rtol=1e-9)
    assert (d.pairs == 18).all() and (d.pairs_dropped == 0).all()
    # a seed flagged for one controller is dropped from the pair and counted
    runs.loc[(runs.controller == "b") & (runs.dlc_bin == 1) & (runs.dlc_seed == 0), "flagged"] = True
    d = paired_differences(s, runs, n_boot=500).set_index("figure")
    assert (d.pairs == 17).all() and (d.pairs_dropped == 1).all()
    np.testing.assert_allclose(d.relative, 0.1, rtol=1e-9)
