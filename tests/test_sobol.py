"""Sobol designs that extend, indices with bootstrap intervals and warnings, convergence tables."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from jaxwind import sobol

A, B = 7.0, 0.1
NAMES = ("x1", "x2", "x3")
BOUNDS = ((-np.pi, np.pi),) * 3


def ishigami(x):
    return np.sin(x[:, 0]) + A * np.sin(x[:, 1]) ** 2 + B * x[:, 2] ** 4 * np.sin(x[:, 0])


def ishigami_exact():
    """Analytic S1, ST and S13 of the Ishigami function (Ishigami & Homma 1990; Sobol' & Levitan 1999)."""
    v1 = 0.5 * (1 + B * np.pi ** 4 / 5) ** 2
    v2 = A ** 2 / 8
    v13 = B ** 2 * np.pi ** 8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    s1 = np.array([v1, v2, 0.0]) / v
    st = np.array([v1 + v13, v2, v13]) / v
    return s1, st, v13 / v


def run(n, second_order=False, seed=3, **kw):
    d = sobol.SobolDesign(NAMES, n, second_order=second_order, seed=seed, bounds=BOUNDS)
    return d, ishigami(d.points()), sobol.indices(d, ishigami(d.points()), **kw)


def test_the_analytic_values_are_the_quoted_ones():
    s1, st, s13 = ishigami_exact()
    np.testing.assert_allclose(s1, [0.3139, 0.4424, 0.0], atol=5e-5)
    np.testing.assert_allclose(st, [0.5576, 0.4424, 0.2437], atol=5e-5)
    assert abs(s13 - 0.2437) < 5e-5


def test_the_sobol_sequence_and_the_design_are_prefix_compatible_and_laid_out_as_salib():
    from scipy.stats import qmc
    from SALib.sample import sobol as salib_sample

    a = qmc.Sobol(6, scramble=True, rng=np.random.default_rng(5)).random(256)
    b = qmc.Sobol(6, scramble=True, rng=np.random.default_rng(5)).random(512)
    np.testing.assert_array_equal(a, b[:256])
    for so in (False, True):
        small = sobol.SobolDesign(NAMES, 256, second_order=so, seed=5)
        big = small.with_base(512)
        np.testing.assert_array_equal(small.matrix(), big.matrix()[:small.n_points])
        np.testing.assert_array_equal(big.matrix(300, 1234), big.matrix()[300:1234])
        u = big.matrix()
        assert u.shape == (512 * (8 if so else 5), 3) and u.min() > 0 and u.max() < 1
        problem = {"num_vars": 3, "names": list(NAMES), "bounds": [[0, 1]] * 3}
        ref = salib_sample.sample(problem, 512, calc_second_order=so, seed=np.random.default_rng(5))
        np.testing.assert_allclose(u, ref + 2.0 ** -31, rtol=0, atol=1e-15)


def test_ishigami_indices_lie_within_their_intervals_and_match_salib():
    from SALib.analyze import sobol as salib_analyze

    s1, st, _ = ishigami_exact()
    d, y, r = run(2 ** 12)
    assert r.outputs == ("y0",) and r.nonfinite == {"y0": 0}
    assert np.all(r.S1_low[0] <= s1) and np.all(s1 <= r.S1_high[0]), (r.S1_low, s1, r.S1_high)
    assert np.all(r.ST_low[0] <= st) and np.all(st <= r.ST_high[0]), (r.ST_low, st, r.ST_high)
    assert np.all(r.S1_half < 0.05) and np.all(r.ST_half > 0)
    assert r.warnings == []
    problem = {"num_vars": 3, "names": list(NAMES), "bounds": [list(b) for b in BOUNDS]}
    ref = salib_analyze.analyze(problem, y, calc_second_order=False, num_resamples=100, seed=1)
    np.testing.assert_allclose(r.S1[0], ref["S1"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.ST[0], ref["ST"], rtol=0, atol=1e-12)
    # the percentile half-widths and SALib's normal-approximation ones estimate the same spread
    np.testing.assert_allclose(r.S1_half[0], ref["S1_conf"], rtol=0.35)
    t = r.table()
    assert list(t.columns[:8]) == ["output", "input", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"]
    assert list(t.input) == list(NAMES) and np.allclose(t.S1, r.S1[0])


def test_the_intervals_are_percentiles_of_a_bootstrap_over_base_samples():
    d, y, r = run(2 ** 10, n_boot=2000)
    # an independent, naive bootstrap (other resamples): the same spread to Monte Carlo error
    z = ((y - y.mean()) / y.std()).reshape(-1, 5)
    rows = np.random.default_rng(99).integers(0, len(z), size=(2000, len(z)))
    a, b, ab = z[rows, 0], z[rows, -1], z[rows, 1:4]
    var = np.var(np.concatenate([a, b], axis=1), axis=1)[:, None]
    st = 0.5 * np.mean((a[..., None] - ab) ** 2, axis=1) / var
    lo, hi = np.percentile(st, [2.5, 97.5], axis=0)
    np.testing.assert_allclose(r.ST_half[0], 0.5 * (hi - lo), rtol=0.1)
    np.testing.assert_allclose(r.ST_low[0] - r.ST[0], lo - np.mean(st, axis=0), rtol=0.2, atol=0.003)
    wide = sobol.indices(d, y, conf=0.99, n_boot=2000)
    narrow = sobol.indices(d, y, conf=0.90, n_boot=2000)
    np.testing.assert_allclose(narrow.ST_half / wide.ST_half, 1.645 / 2.576, rtol=0.12)
    assert np.all(wide.ST_low < r.ST_low) and np.all(r.ST_high < wide.ST_high)


def test_intervals_shrink_as_n_grows():
    small, large = run(2 ** 10)[2], run(2 ** 13)[2]
    # root-N: a factor sqrt(8) ~ 2.8 narrower
    assert np.all(large.S1_half < 0.6 * small.S1_half), (small.S1_half, large.S1_half)
    assert np.all(large.ST_half < 0.6 * small.ST_half), (small.ST_half, large.ST_half)


def test_an_extended_run_gives_exactly_the_indices_of_a_fresh_run(tmp_path):
    old, y_old, r_old = run(2 ** 10)
    # what a finished run stores on disk: the design's state and its outputs in run order
    (tmp_path / "design.json").write_text(json.dumps(old.to_dict()))
    np.save(tmp_path / "y.npy", y_old)

    stored = sobol.SobolDesign.from_dict(json.loads((tmp_path / "design.json").read_text()))
    assert stored == old
    new, x_new = sobol.extend(stored, 2 ** 11)
    assert x_new.shape == (new.n_points - old.n_points, 3)
    y = np.concatenate([np.load(tmp_path / "y.npy"), ishigami(x_new)])
    grown = sobol.indices(new, y)

    fresh_design, y_fresh, fresh = run(2 ** 11)
    assert fresh_design == new
    np.testing.assert_array_equal(y, y_fresh)
    for key in ("S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"):
        np.testing.assert_array_equal(getattr(grown, key), getattr(fresh, key))
    assert not np.array_equal(r_old.S1, fresh.S1)  # the new half did change the estimate

    doc = old.to_dict()
    doc["checksum"] = "0" * 16  # a run drawn by a scipy whose Sobol sequence differs
    with pytest.raises(ValueError, match="checksum"):
        sobol.SobolDesign.from_dict(doc)
    with pytest.raises(ValueError, match="new_base_samples"):
        sobol.extend(old, 2 ** 10)


def test_second_order_ishigami_indices_lie_within_their_intervals():
    from SALib.analyze import sobol as salib_analyze

    _, _, s13 = ishigami_exact()
    d, y, r = run(2 ** 12, second_order=True)
    assert d.block == 8
    problem = {"num_vars": 3, "names": list(NAMES), "bounds": [list(b) for b in BOUNDS]}
    ref = salib_analyze.analyze(problem, y, calc_second_order=True, num_resamples=20, seed=1)
    np.testing.assert_allclose(r.S2[0], ref["S2"], rtol=0, atol=1e-12)  # NaN where SALib has NaN
    exact = {(0, 1): 0.0, (0, 2): s13, (1, 2): 0.0}
    for (i, j), v in exact.items():
        assert r.S2_low[0, i, j] <= v <= r.S2_high[0, i, j], ((i, j), r.S2_low[0, i, j], r.S2_high[0, i, j])
    assert np.isnan(r.S2[0, 2, 0]) and np.isnan(r.S2[0, 1, 1])
    t = r.table()
    pairs = t[t.input.str.contains(":")]
    assert list(pairs.input) == ["x1:x2", "x1:x3", "x2:x3"]
    assert np.isclose(pairs.S2.iloc[1], r.S2[0, 0, 2]) and pairs.S1.isna().all()
    assert len(r.table(second_order=False)) == 3


def test_a_run_at_n_8_warns_and_a_sound_one_does_not():
    _, _, r = run(8)
    assert any("below min_base" in w for w in r.warnings), r.warnings
    assert any("half-width above 0.05" in w for w in r.warnings)
    text = sobol.format_warnings(r)
    assert text.startswith("Sobol indices (N = 8)") and "below min_base" in text
    sound = run(2 ** 12)[2]
    assert sobol.format_warnings(sound) == ""
    strict = sobol.indices(sobol.SobolDesign(NAMES, 2 ** 12, seed=3, bounds=BOUNDS),
                           ishigami(sobol.SobolDesign(NAMES, 2 ** 12, seed=3, bounds=BOUNDS).points()),
                           max_half_width=0.01)
    assert any("S1 half-width above 0.01" in w for w in strict.warnings)


def test_an_index_far_outside_the_unit_interval_and_s1_above_st_warn():
    r = sobol.SobolResult(names=("a", "b"), outputs=("C1",), base_samples=1024, conf=0.95, n_boot=100,
                          S1=np.array([[1.3, 0.5]]), S1_low=np.array([[1.25, 0.45]]), S1_high=np.array([[1.35, 0.55]]),
                          ST=np.array([[1.0, 0.1]]), ST_low=np.array([[0.95, 0.08]]), ST_high=np.array([[1.05, 0.12]]))
    lines = sobol._checks(r, 0.2)
    assert any("S1 outside [0, 1]" in w and "a = 1.300" in w and "b =" not in w for w in lines), lines
    assert any("S1 above ST" in w and "b (0.500 > 0.100)" in w for w in lines), lines
    assert not any("half-width above" in w for w in lines)


def test_a_base_size_that_is_not_a_power_of_two_warns():
    with pytest.warns(sobol.SobolWarning, match="power of 2"):
        d = sobol.SobolDesign(NAMES, 100, bounds=BOUNDS)
    r = sobol.indices(d, ishigami(d.points()))
    assert any("not a power of 2" in w for w in r.warnings)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sobol.SobolDesign(NAMES, 128)


def test_nonfinite_outputs_are_refused_censored_or_dropped():
    d, y, _ = run(2 ** 9)
    y = y.copy()
    bad_rows = np.array([3, 4, 17, 400, 401])  # base samples 0 (rows 3, 4), 3 (17) and 80 (400, 401)
    y[bad_rows[:-1]] = np.nan
    y[bad_rows[-1]] = np.inf
    with pytest.raises(ValueError, match=r"non-finite outputs \(y0: 5 of 2560 rows\).*nonfinite="):
        sobol.indices(d, y)

    censored = sobol.indices(d, y, nonfinite="max")
    manual = y.copy()
    manual[bad_rows] = np.nanmax(y[np.isfinite(y)])
    np.testing.assert_array_equal(censored.S1, sobol.indices(d, manual).S1)
    assert censored.nonfinite == {"y0": 5}
    assert any("5 of 2560 rows non-finite (in 3 of 512 base samples)" in w and "largest" in w
               for w in censored.warnings), censored.warnings
    low = sobol.indices(d, y, nonfinite="min")
    assert not np.allclose(low.S1, censored.S1)

    dropped = sobol.indices(d, y, nonfinite="drop")
    assert dropped.dropped == {"y0": 3}
    keep = np.ones(512, bool)
    keep[[0, 3, 80]] = False
    kept = y.reshape(512, 5)[keep].ravel()
    ref = sobol.indices(d.with_base(509), kept)
    np.testing.assert_allclose(dropped.S1, ref.S1, rtol=1e-13)
    np.testing.assert_array_equal(dropped.ST_low, ref.ST_low)
    assert np.all(np.isfinite(dropped.S1))


def test_several_outputs_are_named_by_their_columns_and_a_constant_one_is_undefined():
    d, y, r = run(2 ** 10)
    frame = pd.DataFrame({"C1": y, "C2": 3.0 * y + 5.0, "C3": np.zeros_like(y), "C4": -y ** 2})
    m = sobol.indices(d, frame)
    assert m.outputs == ("C1", "C2", "C3", "C4") and m.S1.shape == (4, 3)
    np.testing.assert_allclose(m.S1[1], m.S1[0], atol=1e-12)  # scale- and shift-invariant
    np.testing.assert_array_equal(m.S1_low[0], r.S1_low[0])  # same resamples for every output
    assert np.isnan(m.S1[2]).all() and any(w.startswith("C3: constant output") for w in m.warnings)
    assert not np.allclose(m.ST[3], m.ST[0])
    t = m.table()
    assert list(dict.fromkeys(t.output)) == ["C1", "C2", "C3", "C4"] and len(t) == 12


def test_convergence_table_shrinks_and_plots(tmp_path):
    d, y, _ = run(2 ** 12)
    table = sobol.convergence(d, pd.DataFrame({"C1": y, "C2": np.cos(y)}), n_boot=300)
    sizes = sorted(table.N.unique())
    assert sizes == [2 ** e for e in range(4, 13)]
    last = table[table.N == 2 ** 12]
    np.testing.assert_allclose(last.S1[last.output == "C1"], sobol.indices(d, y, n_boot=300).S1[0])
    assert (table.warnings[table.N == 16] > 0).all()
    for o in ("C1", "C2"):
        half = table[table.output == o].groupby("N")[["S1_half", "ST_half"]].mean().mean(axis=1)
        assert half.iloc[-1] < 0.25 * half.iloc[0]
        slope = np.polyfit(np.log(half.index.to_numpy(float)), np.log(half.to_numpy()), 1)[0]
        assert -0.8 < slope < -0.3, slope  # about N^-1/2
        assert (np.diff(half.to_numpy()) < 0).mean() >= 0.75  # monotone-ish
    png = sobol.plot_convergence(table, tmp_path / "conv" / "sobol_convergence.png", title="Ishigami")
    assert png.stat().st_size > 10_000
    with pytest.raises(ValueError, match="sizes"):
        sobol.convergence(d, y, sizes=[16, 2 ** 13])


@pytest.mark.parametrize("kwargs, match", [
    (dict(names=("a", "a"), base_samples=64), "names"),
    (dict(names=("a",), base_samples=1), "base_samples"),
    (dict(names=("a",), base_samples=64, second_order=True), "second_order"),
    (dict(names=("a", "b"), base_samples=64, bounds=((0, 1), (2, 1))), "bounds"),
    (dict(names=("a", "b"), base_samples=64, seed=-1), "seed"),
])
def test_bad_designs_are_refused_with_the_argument_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sobol.SobolDesign(**kwargs)


def test_bad_estimates_are_refused_with_the_argument_named():
    d = sobol.SobolDesign(NAMES, 64)
    y = np.zeros(d.n_points)
    with pytest.raises(ValueError, match="Y must have design.n_points = 320 rows"):
        sobol.indices(d, y[:-1])
    for kw, match in [(dict(conf=1.0), "conf"), (dict(n_boot=5), "n_boot"), (dict(nonfinite="zero"), "nonfinite"),
                      (dict(max_half_width=0), "max_half_width"), (dict(outputs=["a", "b"]), "outputs")]:
        with pytest.raises(ValueError, match=match):
            sobol.indices(d, y, **kw)


def test_janon_first_order_indices_are_right_and_tighter_where_an_input_dominates():
    """Janon et al. (2014): the same analytic S1 within its interval, with a narrower interval than
    Saltelli 2010's on the inputs with large S1; ST (Jansen) unchanged."""
    s1, _, _ = ishigami_exact()
    d, y, sal = run(2 ** 11)
    jan = sobol.indices(d, y, first_order="janon")
    assert np.all(jan.S1_low[0] <= s1) and np.all(s1 <= jan.S1_high[0]), (jan.S1_low, s1, jan.S1_high)
    assert np.all(jan.S1_half[0][:2] < sal.S1_half[0][:2])
    np.testing.assert_array_equal(jan.ST, sal.ST)
    with pytest.raises(ValueError, match="first_order must be one of"):
        sobol.indices(d, y, first_order="homma")
