"""Turbulent and deterministic wind (issue 3; docs/MODEL.md section 3, IEC 61400-1 ed. 3).

Statistical checks run in float64 on 200 seeds of 600 s at the control step 0.01 s; references
are computed independently here (scipy quadrature, Monte Carlo, the standard's formulas).
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy import integrate, optimize, signal, stats  # noqa: E402

import jaxwind  # noqa: E402
from jaxwind import wind as W  # noqa: E402
from jaxwind.simulation import _cast, turbine_keys  # noqa: E402

DT = 0.01
V = 18.0
DURATION = 600.0
N_STEPS = int(round(DURATION / DT))
N_SEEDS = 200
SIGMA_A = 0.16 * (0.75 * V + 5.6)  # IEC 61400-1 ed. 3 eq. (11), class A
L_IEC = 8.1 * 0.7 * 60.0  # 8.1*Lambda1 at an 87 m hub
HANN_CORR = 1.0 + 2.0 * (4.0 / 9.0) + 2.0 * (1.0 / 36.0)


def generate(model, ids, n_steps=N_STEPS, seed=11, dtype=jnp.float64):
    """Series ``(len(ids), n_steps)`` as the engine produces it: init, then sample in a jitted scan."""
    ids = np.asarray(ids)
    keys, _ = turbine_keys(seed, ids)
    state = model.init(keys, len(ids), n_steps, DT, dtype)
    run = jax.jit(lambda s: jax.lax.scan(lambda c, k: model.sample(c, k, DT), s,
                                         jnp.arange(n_steps, dtype=jnp.int32))[1])
    return np.asarray(run(state)).T


def welch_mean(x):
    f, p = signal.welch(x, fs=1.0 / DT, window="hann", nperseg=x.shape[-1], detrend="constant", axis=-1)
    return f, p.mean(0)


def assert_inside_chi2_bands(f, pbar, ref, n_seeds, lo=0.002, hi=1.0, n_bands=20, level=1e-3):
    """Band-pooled ratios generated/reference inside chi-square intervals (Bonferroni)."""
    edges = np.geomspace(lo, hi, n_bands + 1)
    checked = 0
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (f >= a) & (f < b)
        m = int(sel.sum())
        if m == 0:
            continue
        ratio = pbar[sel].sum() / ref[sel].sum()
        nu = 2.0 * n_seeds * m / (HANN_CORR if m > 2 else 1.0 + 2.0 * (4.0 / 9.0) * (m - 1) / m)
        q = level / (2 * n_bands)
        qlo, qhi = stats.chi2.ppf([q, 1 - q], nu) / nu
        assert qlo <= ratio <= qhi, f"band [{a:.4f}, {b:.4f}) Hz: ratio {ratio:.4f} outside [{qlo:.4f}, {qhi:.4f}]"
        checked += 1
    assert checked >= n_bands - 3


def slope(f, p, lo=0.1, hi=1.0):
    sel = (f >= lo) & (f <= hi)
    return np.polyfit(np.log(f[sel]), np.log(p[sel]), 1)[0]


def kaimal_time_scale(f, pbar, lo=0.002, hi=1.0):
    """T of the Kaimal form 4 s2 T/(1 + 6 f T)^(5/3) fitted to the averaged spectrum."""
    sel = (f >= lo) & (f <= hi)

    def res(th):
        s2, t = np.exp(th)
        return np.log(4 * s2 * t) - 5.0 / 3.0 * np.log1p(6 * f[sel] * t) - np.log(pbar[sel])

    return float(np.exp(optimize.least_squares(res, np.log([1.0, 5.0])).x[1]))


def disk_coherence_monte_carlo(f, v, radius, lc, n=400_000, seed=3):
    """gamma2(f) = E[Coh(|x - y|, f)] for x, y uniform on the disk (independent of jaxwind's quadrature)."""
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.random((2, n)))
    th = 2 * np.pi * rng.random((2, n))
    d = np.hypot(r[0] * np.cos(th[0]) - r[1] * np.cos(th[1]), r[0] * np.sin(th[0]) - r[1] * np.sin(th[1]))
    f = np.atleast_1d(f)
    return np.array([np.mean(np.exp(-12.0 * d * np.hypot(fi / v, 0.12 / lc))) for fi in f])


# --------------------------------------------------------------------------------------------
# IEC helpers and analytic spectra
# --------------------------------------------------------------------------------------------
def test_iec_normal_turbulence_formulas():
    for cls, iref in (("A", 0.16), ("B", 0.14), ("C", 0.12)):
        assert W.iec_sigma(15.0, cls) == pytest.approx(iref * (0.75 * 15.0 + 5.6), rel=1e-14)
    assert W.iec_length_scale(87.0) == pytest.approx(340.2, rel=1e-12)
    assert W.iec_length_scale(40.0) == pytest.approx(8.1 * 0.7 * 40.0, rel=1e-12)
    # the Kaimal spectrum integrates to sigma**2 and has integral time scale S(0)/(4 sigma^2) = L/V
    total, _ = integrate.quad(lambda f: W.kaimal_psd(f, V, 2.0, 340.2), 0, np.inf, limit=400)
    assert total == pytest.approx(4.0, rel=1e-6)
    assert W.kaimal_psd(0.0, V, 2.0, 340.2) / (4 * 4.0) == pytest.approx(340.2 / V, rel=1e-12)


def test_disk_coherence_matches_monte_carlo_and_asymptotes():
    f = np.array([0.0, 0.01, 0.05, 0.2, 1.0])
    mc = disk_coherence_monte_carlo(f, 15.0, 57.5, 340.2)
    ours = W.disk_coherence(f, 15.0, 57.5, 340.2)
    np.testing.assert_allclose(ours, mc, rtol=0.01, atol=2e-4)
    # far above the rotor's crossing frequency gamma2 -> 8/a^2, a = 24 R f/V
    a = 24 * 57.5 * 50.0 / 15.0
    assert W.disk_coherence(50.0, 15.0, 57.5, 340.2) == pytest.approx(8 / a**2, rel=0.02)


# --------------------------------------------------------------------------------------------
# Spectral model
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("rotor_average", [False, True])
def test_spectral_bins_are_exact_after_interpolation(rotor_average):
    """Random phases: the controller-step series carries exactly S(f_k) df (times gamma2) on every
    synthesised bin, and its sample variance is exactly the discrete target, seed by seed."""
    model = W.KaimalTurbulence(V, SIGMA_A, rotor_average=rotor_average)
    x = generate(model, np.arange(4), n_steps=N_STEPS)
    f, lines = model.line_variances(N_STEPS, DT)
    n_bins = f.size
    spec = 2.0 * np.abs(np.fft.rfft(x, axis=-1)[:, :n_bins]) ** 2 / N_STEPS**2
    keep = lines[0] > 0
    np.testing.assert_allclose(spec[:, keep], np.broadcast_to(lines[0, keep], spec[:, keep].shape), rtol=1e-8)
    ref = model.psd(f[keep]) / DURATION  # analytic S(f) df at the bins
    np.testing.assert_allclose(lines[0, keep], ref, rtol=1e-12)
    np.testing.assert_allclose(x.var(axis=1), model.expected_sample_variance(DURATION, DT), rtol=1e-9)
    # the record lacks energy below 1/600 Hz: 90-95 % of sigma1^2 without rotor averaging
    if not rotor_average:
        assert 0.88 < model.expected_sample_variance(DURATION, DT) / SIGMA_A**2 < 0.96


@pytest.fixture(scope="module")
def gaussian_spectral():
    model = W.turbulent_wind(V, "A", gaussian=True).components[1]
    return model, generate(model, np.arange(N_SEEDS), seed=101)


def test_spectral_gaussian_variance_and_ti(gaussian_spectral):
    model, x = gaussian_spectral
    var = x.var(axis=1)
    target = model.expected_sample_variance(DURATION, DT)
    assert var.mean() == pytest.approx(target, rel=0.03)
    # Rayleigh amplitudes: the sample variance scatters from seed to seed as real records do
    assert 0.1 < var.std() / var.mean() < 0.3
    # turbulence intensity: the class formula, less the energy a 600 s record cannot hold
    ti = np.sqrt(var.mean()) / V
    assert ti == pytest.approx(np.sqrt(target) / V, rel=0.015)
    assert 0.94 < ti / (SIGMA_A / V) < 0.99


def test_spectral_gaussian_spectrum_slope_time_scale_and_marginal(gaussian_spectral):
    model, x = gaussian_spectral
    f, pbar = welch_mean(x)
    assert_inside_chi2_bands(f, pbar, model.psd(f), N_SEEDS)
    assert slope(f, pbar) == pytest.approx(slope(f[1:], model.psd(f[1:])), abs=0.03)
    assert slope(f, pbar, 0.3, 1.0) == pytest.approx(-5.0 / 3.0, abs=0.06)
    assert kaimal_time_scale(f, pbar) == pytest.approx(L_IEC / V, rel=0.10)
    assert abs(stats.skew(x, axis=None)) < 0.1
    assert stats.kurtosis(x, axis=None, fisher=False) == pytest.approx(3.0, abs=0.2)


def test_spectral_rotor_average_matches_coherence_filtered_spectrum():
    model = W.turbulent_wind(V, "A", gaussian=True, rotor_average=True).components[1]
    x = generate(model, np.arange(N_SEEDS), seed=202)
    f, pbar = welch_mean(x)
    ref = W.kaimal_psd(f, V, SIGMA_A, L_IEC) * W.disk_coherence(f, V, 57.5, L_IEC)
    np.testing.assert_allclose(model.psd(f), ref, rtol=1e-12)
    assert_inside_chi2_bands(f, pbar, ref, N_SEEDS)
    # the rotor removes most of the variance above ~0.05 Hz: far below the point spectrum
    sel = (f > 0.3) & (f < 1.0)
    assert np.mean(pbar[sel] / W.kaimal_psd(f[sel], V, SIGMA_A, L_IEC)) < 0.05
    assert x.var(axis=1).mean() == pytest.approx(model.expected_sample_variance(DURATION, DT), rel=0.04)


# --------------------------------------------------------------------------------------------
# Filter model
# --------------------------------------------------------------------------------------------
def test_filter_kaimal_fit_and_discretisation():
    model = W.FilterTurbulence(V, SIGMA_A, L_IEC)
    f = np.geomspace(0.002, 1.0, 300)
    np.testing.assert_allclose(model.continuous_psd(f), W.kaimal_psd(f, V, SIGMA_A, L_IEC), rtol=0.025)
    np.testing.assert_allclose(model.psd(f, DT), model.continuous_psd(f), rtol=0.005)
    assert model.stationary_variance(DT) == pytest.approx(SIGMA_A**2, rel=1e-10)
    rot = W.FilterTurbulence(V, SIGMA_A, L_IEC, rotor_average=True)
    ref = W.kaimal_psd(f, V, SIGMA_A, L_IEC) * W.disk_coherence(f, V, 57.5, L_IEC)
    np.testing.assert_allclose(rot.continuous_psd(f), ref, rtol=0.04)
    # the memory does not grow with the horizon
    keys, _ = turbine_keys(0, np.arange(3))
    short = model.init(keys, 3, 100, DT, jnp.float64)
    long = model.init(keys, 3, 10**8, DT, jnp.float64)
    assert jax.tree_util.tree_map(jnp.shape, short) == jax.tree_util.tree_map(jnp.shape, long)


def test_filter_benchmark_shape_is_the_second_order_filter():
    l_b, ti = 600.0, 0.12
    model = W.FilterTurbulence(V, ti * V, l_b, shape="benchmark")
    t = l_b / (2 * np.pi * V)
    w = 2 * np.pi * np.geomspace(1e-4, 10.0, 200)
    _, h = signal.freqs([0.4 * t, 1.0], np.polymul([t, 1.0], [0.25 * t, 1.0]), worN=w)
    var, _ = integrate.quad(lambda om: abs(np.polyval([0.4 * t, 1], 1j * om)
                                           / (np.polyval([t, 1], 1j * om) * np.polyval([0.25 * t, 1], 1j * om))) ** 2
                            / np.pi, 0, np.inf, limit=500)
    expected = 2 * np.abs(h) ** 2 * (ti * V) ** 2 / var
    np.testing.assert_allclose(model.continuous_psd(w / (2 * np.pi)), expected, rtol=1e-6)
    assert model.stationary_variance(DT) == pytest.approx((ti * V) ** 2, rel=1e-10)


@pytest.mark.parametrize("rotor_average", [False, True])
def test_filter_spectrum_matches_its_transfer_function(rotor_average):
    model = W.turbulent_wind(V, "A", model="filter", rotor_average=rotor_average).components[1]
    x = generate(model, np.arange(N_SEEDS), seed=303)
    f, pbar = welch_mean(x)
    assert_inside_chi2_bands(f, pbar, model.psd(f, DT), N_SEEDS)
    assert x.var(axis=1).mean() == pytest.approx(model.expected_sample_variance(DURATION, DT), rel=0.03)
    assert abs(stats.skew(x, axis=None)) < 0.1
    assert stats.kurtosis(x, axis=None, fisher=False) == pytest.approx(3.0, abs=0.2)
    if not rotor_average:
        assert kaimal_time_scale(f, pbar) == pytest.approx(L_IEC / V, rel=0.10)
        assert slope(f, pbar, 0.3, 1.0) == pytest.approx(-5.0 / 3.0, abs=0.08)


# --------------------------------------------------------------------------------------------
# Reproducibility
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, dtype", [
    (dict(gaussian=True, rotor_average=True), jnp.float32),
    (dict(gaussian=True, rotor_average=True), jnp.float64),
    (dict(grid_dt=0.25), jnp.float32),
    (dict(model="filter", rotor_average=True), jnp.float32),
    (dict(model="filter", rotor_average=True), jnp.float64),
    (dict(model="filter", filter_shape="benchmark", turbulence=None, ti=0.12), jnp.float32),
], ids=["spectral-gauss-rotor-f32", "spectral-gauss-rotor-f64", "spectral-0.25s-f32", "filter-rotor-f32",
        "filter-rotor-f64", "filter-benchmark-f32"])
def test_same_turbine_same_wind_across_batches_and_chunks(kwargs, dtype):
    kwargs = dict(kwargs)
    cls = kwargs.pop("turbulence", "B")
    wind = _cast(W.turbulent_wind(V, cls, **kwargs), dtype)
    n = 1500
    alone = generate(wind, [5], n_steps=n, dtype=dtype)[0]
    assert np.std(alone) > 0
    for ids, pos in ((np.arange(10), 5), (np.arange(3, 9), 2), (np.arange(100)[::-1], 94)):
        np.testing.assert_array_equal(generate(wind, ids, n_steps=n, dtype=dtype)[pos], alone)
    # another turbine index gets other wind
    assert not np.array_equal(generate(wind, [6], n_steps=n, dtype=dtype)[0], alone)


@pytest.mark.parametrize("kwargs", [dict(), dict(gaussian=True, rotor_average=True), dict(model="filter")],
                         ids=["spectral", "spectral-gauss-rotor", "filter"])
def test_a_seed_gives_the_same_wind_in_float32_and_float64(kwargs):
    # drawn once (in float64 for the spectral model), then cast: a float32/float64 comparison
    # compares one wind (issue 36: 18.26 against 17.61 m/s at t = 0 before)
    wind = W.turbulent_wind(V, "B", **kwargs)
    ids = np.arange(4)
    w64 = generate(_cast(wind, jnp.float64), ids, n_steps=1500, dtype=jnp.float64)
    w32 = generate(_cast(wind, jnp.float32), ids, n_steps=1500, dtype=jnp.float32)
    assert np.std(w64) > 0.2
    np.testing.assert_allclose(w32, w64, rtol=0, atol=2e-5 * V)


def test_per_turbine_parameters_are_reproducible():
    means = np.linspace(14.0, 22.0, 40)
    for model in ("spectral", "filter"):
        full = generate(W.turbulent_wind(means, "A", model=model, rotor_average=True), np.arange(40), n_steps=800)
        part = generate(W.turbulent_wind(means[17:23], "A", model=model, rotor_average=True), np.arange(17, 23),
                        n_steps=800)
        np.testing.assert_array_equal(full[17:23], part)


# --------------------------------------------------------------------------------------------
# Engine
# --------------------------------------------------------------------------------------------
ENGINE_CFG = jaxwind.SimConfig(duration_s=20, record_every_s=0.1, noise=False)


@pytest.fixture(scope="module")
def calm_pitch_std():
    calm = jaxwind.simulate(jaxwind.IBC(), jaxwind.ConstantWind(22.0), config=ENGINE_CFG, n_turbines=3, key=4)
    return calm.channels["pitch_deg"].std(axis=1)


@pytest.mark.parametrize("model", ["spectral", "filter"])
def test_turbulent_wind_plugs_into_the_engine(model, calm_pitch_std):
    wind = W.turbulent_wind(22.0, "C", model=model, rotor_average=True)
    res = jaxwind.simulate(jaxwind.IBC(), wind, config=ENGINE_CFG, n_turbines=3, key=4)
    assert not res.metrics["flagged"].any()
    assert np.all(np.isfinite(res.metrics["C1"]))
    rec = res.channels["wind_speed"]
    # the engine saw exactly this model's wind for each turbine's key
    own = generate(_cast(wind, jnp.float32), np.arange(3), n_steps=ENGINE_CFG.n_steps, seed=4, dtype=jnp.float32)
    np.testing.assert_allclose(rec, own[:, ::10], rtol=1e-6)
    assert np.all(rec.std(axis=1) > 0.05)
    assert not np.allclose(rec[0], rec[1])
    # without sensor noise the pitch follows the turbulence, and sits still in a constant wind
    assert np.all(res.channels["pitch_deg"].std(axis=1) > 0.1)
    assert np.all(calm_pitch_std < 0.01)


# --------------------------------------------------------------------------------------------
# Deterministic profiles: the IEC extreme operating gust
# --------------------------------------------------------------------------------------------
def test_extreme_operating_gust():
    v_hub, d, lam1 = 15.0, 115.0, 42.0
    sigma1 = 0.16 * (0.75 * v_hub + 5.6)
    v_gust = min(1.35 * (0.8 * 1.4 * 50.0 - v_hub), 3.3 * sigma1 / (1 + 0.1 * d / lam1))  # IEC eq. (17)
    assert W.iec_eog_amplitude(v_hub, "I", "A") == pytest.approx(v_gust, rel=1e-12)
    wind = W.iec_eog(v_hub, start_s=5.0, turbine_class="I", turbulence="A")
    x = generate(wind, [0], n_steps=2000)[0]
    t = np.arange(2000) * DT
    tau = (t - 5.0) / 10.5
    inside = (tau >= 0) & (tau <= 1)
    shape = np.where(inside, -0.37 * v_gust * np.sin(3 * np.pi * tau) * (1 - np.cos(2 * np.pi * tau)), 0.0)
    np.testing.assert_allclose(x, v_hub + shape, atol=1e-9)
    assert x.max() == pytest.approx(v_hub + 0.74 * v_gust, rel=1e-6)
    assert x.min() < v_hub - 0.25 * v_gust
    with pytest.raises(ValueError, match="below 0 m/s"):
        W.iec_eog(0.5, turbulence="A")


def test_mean_profile_plus_turbulence_sums():
    ramp = jaxwind.ramp_wind(0.0, 10.0, 14.0, 20.0, 20.0)
    turb = W.FilterTurbulence(17.0, 2.0)
    both = generate(W.SumWind((ramp, turb)), [2], n_steps=2000)[0]
    # SumWind folds the key with the component index; reproduce each part with its own key
    keys, _ = turbine_keys(11, [2])
    k1 = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    st = turb.init(k1, 1, 2000, DT, jnp.float64)
    parts = np.asarray(jax.lax.scan(lambda c, k: turb.sample(c, k, DT), st, jnp.arange(2000, dtype=jnp.int32))[1])[:, 0]
    t = np.arange(2000) * DT
    np.testing.assert_allclose(both, np.interp(t, [0, 10, 20], [14, 20, 20]) + parts, atol=1e-9)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("call, match", [
    (lambda: W.turbulent_wind(-5.0, "A"), r"mean_speed .*\(0, inf\) m/s"),
    (lambda: W.turbulent_wind(0.0, "A"), r"mean_speed"),
    (lambda: W.turbulent_wind(np.array([12.0, np.nan]), "A"), r"mean_speed must be finite"),
    (lambda: W.turbulent_wind(15.0, ti=0.0), r"ti .*\(0, 0.5\]"),
    (lambda: W.turbulent_wind(15.0, ti=-0.1), r"ti .*\(0, 0.5\]"),
    (lambda: W.turbulent_wind(15.0, ti=1.5), r"ti .*\(0, 0.5\]"),
    (lambda: W.turbulent_wind(15.0, "D"), r"turbulence class must be one of 'A', 'B', 'C'"),
    (lambda: W.turbulent_wind(15.0, "A", ti=0.1), r"not both"),
    (lambda: W.turbulent_wind(15.0, "A", model="fft"), r"wind model must be one of"),
    (lambda: W.turbulent_wind(15.0, "A", grid_dt=1.0), r"grid_dt must be in \(0, 0.5\] s"),
    (lambda: W.turbulent_wind(15.0, "A", hub_height=-1.0), r"hub_height"),
    (lambda: W.turbulent_wind(15.0, "A", model="filter", filter_shape="x"), r"filter shape must be one of"),
    (lambda: W.KaimalTurbulence(15.0, -1.0).validate(600.0), r"sigma .*\(0, inf\) m/s"),
    (lambda: W.KaimalTurbulence(np.ones(3) * 15, np.ones(4)).validate(600.0), r"disagree on the number of turbines"),
    (lambda: W.FilterTurbulence(15.0, 2.0, rotor_radius=5000.0, rotor_average=True).validate(600.0),
     r"rotor_radius/coherence_scale must be in"),
    (lambda: W.iec_eog(15.0, turbine_class="IV"), r"turbine_class must be one of 'I', 'II', 'III'"),
    (lambda: W.GustWind(-1.0).validate(10.0), r"v_gust"),
    (lambda: W.TimeSeriesWind(np.array([0.0, 100.0]), np.array([15.0, 16.0])).validate(600.0),
     r"time_s covers \[0, 100\] s but the run needs \[0, 600\] s"),
])
def test_bad_input_raises_clear_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_engine_reports_bad_wind_before_running():
    bad = W.SumWind((jaxwind.ConstantWind(18.0), W.KaimalTurbulence(-18.0, 2.0)))
    with pytest.raises(ValueError, match="mean_speed"):
        jaxwind.simulate(jaxwind.IBC(), bad, config=jaxwind.SimConfig(duration_s=1.0))
    short = jaxwind.TimeSeriesWind(np.array([0.0, 5.0]), np.array([18.0, 18.0]))
    with pytest.raises(ValueError, match="time_s covers"):
        jaxwind.simulate(jaxwind.IBC(), short, config=jaxwind.SimConfig(duration_s=10.0))


def test_turbulent_wind_runs_sharded_over_two_devices():
    """The wind states keep the turbine axis first, so the engine shards them like the plant; in a
    sharded run every turbine sees its own wind (subprocess: the device count is set before JAX
    starts)."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import jaxwind as jw
        jw.use_cpu_devices(2)
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        cfg = jw.SimConfig(duration_s=5.0, dtype="float64", record_every_s=0.5)
        means = np.linspace(20, 23, 4)
        spectral = jw.turbulent_wind(means, "C", rotor_average=True)
        filt = jw.turbulent_wind(means, "C", model="filter", rotor_average=True).components[1]
        wind = jw.SumWind(spectral.components + (filt,))  # both kinds of state in one run
        two = jw.simulate(jw.IBC(), wind, config=cfg, devices=2)
        assert not two.metrics["flagged"].any()
        # the wind each turbine saw on its device is its own series, as computed on one device
        from jaxwind.simulation import _cast, turbine_keys
        w = _cast(wind, jax.numpy.float64)
        state = w.init(turbine_keys(0, np.arange(4))[0], 4, cfg.n_steps, cfg.control_dt, jax.numpy.float64)
        steps = jax.numpy.arange(cfg.n_steps, dtype=jax.numpy.int32)
        own = np.asarray(jax.lax.scan(lambda c, k: w.sample(c, k, cfg.control_dt), state, steps)[1]).T[:, ::50]
        np.testing.assert_allclose(two.channels["wind_speed"], own, rtol=1e-12)
        print("OK")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")
