"""Loads with pCrunch's conventions: DELs, statistics, lifetime scaling, bin weights, energy."""

import math

import numpy as np
import pandas as pd
import pytest

from jaxwind import loads

T = np.arange(0.0, 100.0 + 1e-9, 0.05)  # a 100 s record at 20 Hz


def sine(amplitude=3.0, cycles=20, mean=10.0):
    return mean + amplitude * np.sin(2 * np.pi * cycles * T / T[-1])


def noise(seed=0):
    return np.cumsum(np.random.default_rng(seed).normal(size=T.size))


def test_del_of_a_sine_is_its_range_and_matches_pcrunch():
    a, n = 3.0, 20
    y = sine(a, n)
    # closed form: n cycles of range 2A, so the DEL at N_eq = n is 2A, whatever m
    for m in (3.0, 4.0, 10.0):
        assert loads.damage_equivalent_load(y, m, n) == pytest.approx(2 * a, rel=1e-6)
        # binned: the one occupied bin's midpoint, within half a bin of 2A (100 bins over a 1-wide range)
        assert loads.del_binned(y, m, n) == pytest.approx(2 * a, abs=0.5 / 100 + 1e-9)
    # lifetime: 20 years of this record, N_life = 1e7: (T_life*n/T*(2A)**m / 1e7)**(1/m)
    t_life = 20 * 365 * 86400.0
    m = 4.0
    exact = (t_life * n / T[-1] * (2 * a) ** m / 1e7) ** (1 / m)
    short = loads.damage_equivalent_load(y, m, T[-1])  # 1 Hz DEL
    assert loads.lifetime_del([short], [1.0], m, n_eq_life=1e7) == pytest.approx(exact, rel=1e-9)
    pcrunch = pytest.importorskip("pCrunch")
    for series, n_eq in ((y, n), (noise(), T[-1])):
        assert loads.del_binned(series, 4.0, n_eq) == pcrunch.FatigueParams(slope=4.0).compute_del(series, n_eq)


def test_goodman_and_binning_match_pcrunch():
    pcrunch = pytest.importorskip("pCrunch")
    y = 60.0 + 0.3 * noise(1) + sine(5.0, 30, 0.0)  # every cycle's mean well above 0
    fp = pcrunch.FatigueParams(slope=3.0, ultimate_stress=120.0, bins=50)
    assert loads.del_binned(y, 3.0, 100.0, bins=50, ultimate_load=120.0) == fp.compute_del(y, 100.0, goodman=True)
    # the correction raises the DEL of a history with a positive mean
    assert loads.del_binned(y, 3.0, 100.0, ultimate_load=120.0) > loads.del_binned(y, 3.0, 100.0)
    counts, ranges = loads.rainflow_counts(y, bins=50)
    n_ref, s_ref = fp.get_rainflow_counts(y, 50)
    np.testing.assert_array_equal(counts, n_ref) and np.testing.assert_array_equal(ranges, s_ref)
    with pytest.raises(ValueError, match="ultimate_load 50 is not above the largest cycle mean"):
        loads.del_binned(y, 3.0, 100.0, ultimate_load=50.0)


def frame():
    return pd.DataFrame({"time_s": T, "shaft_torque": 1e6 * sine(), "tower_base_moment": 1e5 * noise(2),
                         "gen_speed": 162 + noise(3)})


def test_statistics_and_fatigue_table_match_pcrunch():
    pcrunch = pytest.importorskip("pCrunch")
    df = frame()
    stats = loads.channel_statistics(df)
    assert list(stats.columns) == ["min", "max", "mean", "std", "median", "abs_max", "integrated"]
    ref = pcrunch.AeroelasticOutput(df.rename(columns={"time_s": "Time"}).to_dict("list"),
                                    fatigue_channels={"shaft_torque": pcrunch.FatigueParams(slope=4.0),
                                                      "tower_base_moment": pcrunch.FatigueParams(slope=4.0)})
    summary = ref.summary_stats()
    for ch in ("shaft_torque", "tower_base_moment", "gen_speed"):
        for ours, theirs in (("min", "min"), ("max", "max"), ("mean", "mean"), ("std", "std"),
                             ("median", "median"), ("abs_max", "abs"), ("integrated", "integrated")):
            assert stats.loc[ch, ours] == pytest.approx(summary[ch][theirs], rel=1e-12), (ch, ours)
    table = loads.fatigue_table(df).set_index("channel")
    dels, _ = ref.get_DELs()
    for ch in ("shaft_torque", "tower_base_moment"):
        assert table.loc[ch, "del_1hz"] == pytest.approx(dels[ch], rel=1e-12)
        assert table.loc[ch, "del_life"] == pytest.approx(
            dels[ch] * (20 * 365 * 86400.0 / 1e7) ** 0.25, rel=1e-12)
    with pytest.raises(ValueError, match="fatigue channel 'nope' is not in the frame"):
        loads.fatigue_table(df, {"nope": loads.FatigueChannel(4.0)})


def test_lifetime_del_and_annual_energy_by_hand():
    # two bins, 1 Hz DELs 1000 and 2000, 60 % and 30 % of the lifetime, m = 4:
    # (0.6*1000**4 + 0.3*2000**4)**(1/4) at N_life = T_life*1 Hz
    hand = (0.6 * 1e12 + 0.3 * 16e12) ** 0.25
    assert loads.lifetime_del([1e3, 2e3], [0.6, 0.3], 4.0) == pytest.approx(hand, rel=1e-12)
    # at N_life = 1e7 over 20 years: times (T_life/1e7)**(1/4)
    factor = (20 * 365 * 86400.0 / 1e7) ** 0.25
    assert loads.lifetime_del([1e3, 2e3], [0.6, 0.3], 4.0, n_eq_life=1e7) == pytest.approx(hand * factor, rel=1e-12)
    # normalised weights (pCrunch's): 2/3 and 1/3; availability 0.9 scales the damage
    assert loads.lifetime_del([1e3, 2e3], [0.6, 0.3], 4.0, normalize=True) == pytest.approx(
        (2 / 3 * 1e12 + 1 / 3 * 16e12) ** 0.25, rel=1e-12)
    assert loads.lifetime_del([1e3, 2e3], [0.6, 0.3], 4.0, availability=0.9) == pytest.approx(hand * 0.9**0.25)
    with pytest.raises(ValueError, match=r"bins \[1\] are not"):
        loads.lifetime_del([1e3, np.nan], [0.6, 0.3], 4.0)
    # energy: 8760 h * (0.2*1 MW + 0.1*3 MW) = 4.38e6 kWh
    assert loads.annual_energy_kwh([1e6, 3e6], [0.2, 0.1]) == pytest.approx(8760 * 500.0, rel=1e-12)
    with pytest.raises(ValueError, match="summing to at most 1"):
        loads.annual_energy_kwh([1e6, 3e6], [0.8, 0.7])


def test_weibull_bin_weights():
    centres = np.arange(4.0, 25.0, 2.0)  # bins 3-5, ..., 23-25 m/s
    edges = np.arange(3.0, 26.0, 2.0)
    # IEC class I: Rayleigh with Vave = 0.2*50 = 10 m/s, F(V) = 1 - exp(-pi/4*(V/10)**2)
    hand = np.diff(1 - np.exp(-np.pi / 4 * (edges / 10.0) ** 2))
    np.testing.assert_allclose(loads.weibull_bin_weights(centres, iec_class="I"), hand, rtol=1e-12)
    np.testing.assert_allclose(loads.weibull_bin_weights(edges, edges=True, mean_speed=10.0), hand, rtol=1e-12)
    np.testing.assert_allclose(loads.weibull_bin_weights(centres, scale=20 / math.sqrt(math.pi)), hand, rtol=1e-12)
    stats = pytest.importorskip("scipy.stats")
    w = loads.weibull_bin_weights(centres, mean_speed=8.5, k=1.8)
    a = 8.5 / math.gamma(1 + 1 / 1.8)
    np.testing.assert_allclose(w, np.diff(stats.weibull_min.cdf(edges, 1.8, scale=a)), rtol=1e-12)
    assert w.sum() < 1
    with pytest.raises(ValueError, match="exactly one of mean_speed, scale, iec_class"):
        loads.weibull_bin_weights(centres, 10.0, iec_class="I")
    with pytest.raises(ValueError, match="Rayleigh distribution \\(k = 2\\)"):
        loads.weibull_bin_weights(centres, iec_class="II", k=3.0)
    with pytest.raises(ValueError, match="iec_class must be one of"):
        loads.weibull_bin_weights(centres, iec_class="IV")


def test_chunk_dels_is_unchanged_for_the_monte_carlo_runner():
    rows = np.stack([sine(1.0), sine(2.0)])
    shaft, tower = loads.chunk_dels(rows, rows * 3, 4.0, 3.0, 20.0)
    np.testing.assert_allclose(shaft, [2.0, 4.0], rtol=1e-6)
    np.testing.assert_allclose(tower, [6.0, 12.0], rtol=1e-6)


#: Load histories of different kinds (``rng``, ``n`` points at 0.1 s).
HISTORY_KINDS = {
    "noisy": lambda rng, n, t: np.cumsum(rng.normal(size=n)) * 0.1 + rng.normal(size=n),
    "narrow": lambda rng, n, t: 5.0 + np.sin(0.3 * t) + 0.05 * rng.normal(size=n),
    "drifting": lambda rng, n, t: np.sin(0.3 * t) * np.exp(-t / 100.0) + 1e-3 * np.cumsum(rng.normal(size=n)),
    "heavy": lambda rng, n, t: rng.normal(size=n) ** 3,
    "quantised": lambda rng, n, t: np.round(rng.normal(size=n) * 3) / 3,  # points on the class boundaries
    "held": lambda rng, n, t: np.repeat(rng.normal(size=n // 10), 10),
    "grid": lambda rng, n, t: rng.integers(0, 65, size=n) * 0.125 - 3.0,
}


def _histories(rng, n, count, kinds):
    """``count`` histories of ``n`` points, the ``kinds`` of ``HISTORY_KINDS`` in turn."""
    t = np.arange(n) * 0.1
    return [HISTORY_KINDS[kinds[i % len(kinds)]](rng, n, t) for i in range(count)]


def _degenerate_histories(n):
    """A line, a constant, one hump and a history with a NaN."""
    hump = np.r_[np.linspace(0.0, 1.0, n // 2), np.linspace(1.0, 0.0, n - n // 2)]
    return [np.linspace(0.0, 1.0, n), np.full(n, 2.0), hump, np.r_[np.nan, np.ones(n - 1)]]


def test_batched_rainflow_equals_fatpack_row_by_row():
    """``damage_equivalent_loads`` counts all rows at once; its DELs must be fatpack's ranges of
    every row (``damage_equivalent_load``, which calls ``fatpack.find_rainflow_ranges``), for noisy,
    narrow-band, drifting, heavy-tailed and degenerate histories of different kinds in one batch."""
    fatpack = pytest.importorskip("fatpack")
    n = 3000
    rows = np.array(_histories(np.random.default_rng(4), n, 24, ("noisy", "narrow", "drifting", "heavy"))
                    + _degenerate_histories(n))
    for m in (3.0, 4.0, 10.0):
        batch = loads.damage_equivalent_loads(rows, m, 300.0)
        one = np.array([loads.damage_equivalent_load(r, m, 300.0) for r in rows])
        np.testing.assert_array_equal(np.isnan(batch), np.isnan(one))
        np.testing.assert_allclose(batch, one, rtol=1e-12, atol=0.0)
    # and against fatpack directly on a noisy row: the sum of its ranges**m
    ranges = fatpack.find_rainflow_ranges(rows[0])
    assert batch[0] == pytest.approx((np.sum(ranges**10.0) / 300.0) ** 0.1, rel=1e-12)


def test_rows_that_finish_early_leave_the_lockstep_count_unchanged(monkeypatch):
    """The lockstep rainflow pass retires finished rows every ``_RETIRE_EVERY`` iterations: with
    rows of very different lengths and retirements every few iterations, every row's power sum,
    cycle count and residue are those of the row counted alone."""
    rng = np.random.default_rng(11)
    lengths = np.array([5, 400, 37, 1200, 2, 90, 1200, 11])
    rev = np.zeros((len(lengths), lengths.max()))
    for i, k in enumerate(lengths):
        walk = np.cumsum(rng.normal(size=k + 1))
        rev[i, :k] = np.diff(walk)[:k] * np.where(np.arange(k) % 2, 1.0, -1.0) + rng.normal(size=k) * 0.1
    monkeypatch.setattr(loads, "_RETIRE_EVERY", 3)
    power, cycles, stack, top = loads._rainflow_power_sums(rev, lengths, 4.0)
    assert cycles.min() == 0 and cycles.max() > 100  # rows that close nothing beside rows that close many
    for i, k in enumerate(lengths):
        p1, c1, s1, t1 = loads._rainflow_power_sums(rev[i:i + 1, :k], lengths[i:i + 1], 4.0)
        assert p1[0] == power[i] and c1[0] == cycles[i] and t1[0] == top[i]
        np.testing.assert_array_equal(s1[0, :t1[0]], stack[i, :top[i]])


def test_the_compiled_count_gives_the_numpy_count_bit_for_bit(monkeypatch):
    """With Numba (the ``fast`` extra) the DELs are counted by compiled loops: their reversals are
    ``fatpack.find_reversals``'s row by row, and their DELs the NumPy lockstep pass's bit for bit,
    from float64 or float32 rows, noisy, narrow-band, quantised (points on the class boundaries),
    held, heavy-tailed and degenerate."""
    fatpack = pytest.importorskip("fatpack")
    pytest.importorskip("numba")
    kernels = loads._kernels()
    n = 2000
    rows = np.array(_histories(np.random.default_rng(7), n, 60, ("noisy", "narrow", "quantised", "heavy", "held", "grid"))
                    + _degenerate_histories(n) + [np.r_[0.0, 1.0, 0.0, 1.0, np.ones(n - 4)]])
    bounds, rev, fallback = np.empty(68), np.empty(n + 1), 0
    for i, r in enumerate(rows):
        try:
            ref = None if loads._degenerate(r) or loads._turning_points(r)[1] < 2 else fatpack.find_reversals(r, 64)[0]
        except IndexError:
            ref = None
        got = kernels["_row_reversals_kernel"](r, 64, bounds, rev)
        assert (got < 0) == (ref is None), i
        fallback += got < 0
        if ref is not None:
            np.testing.assert_array_equal(rev[:got], ref)
    assert fallback == 4  # the line, the constant, the NaN and the two half cycles
    for data in (rows, rows.astype(np.float32)):
        compiled = {m: loads.damage_equivalent_loads(data, m, 200.0) for m in (3.0, 4.0, 10.0)}
        with monkeypatch.context() as mp:
            mp.setattr(loads, "_kernels", lambda: {})
            for m, got in compiled.items():
                np.testing.assert_array_equal(got, loads.damage_equivalent_loads(data, m, 200.0))
