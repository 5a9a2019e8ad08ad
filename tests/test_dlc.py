"""IEC DLC 1.2: bins x seeds through the chunk runner, per-bin rows and the lifetime aggregation."""

import numpy as np
import pandas as pd
import pytest

from jaxwind import loads
from jaxwind import study as st
from jaxwind.cli import main
from jaxwind.study.dlc import bin_weights, dlc_table, run_dlc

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
    f.write_text(STUDY)
    s = st.load_study(f)
    t = dlc_table(s)
    assert len(t) == 6 and list(t.wind_speed) == [8, 8, 14, 14, 20, 20] and t.wind_seed.nunique() == 6
    res = run_dlc(s, tmp_path / "o", progress=False)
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
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "o" / "dlc_bins.csv"), res.bins, check_dtype=False)


@pytest.mark.parametrize("patch, match", [
    (("seeds = 2", "seeds = 0"), "dlc.seeds must be an integer in"),
    (("wind_speeds = [8.0, 14.0, 20.0]", "wind_speeds = [14.0, 8.0]"), "at least 2 increasing numbers"),
    (("turbine_class = \"II\"", "turbine_class = \"IV\""), "dlc.turbine_class must be"),
    (("seeds = 2", "seeds = 2\nmean_wind_speed = 7.0"), "both set the wind distribution"),
])
def test_bad_dlc_tables_name_the_key(tmp_path, patch, match):
    f = tmp_path / "s.toml"
    f.write_text(STUDY.replace(*patch))
    with pytest.raises(ValueError, match=match):
        st.load_study(f)
