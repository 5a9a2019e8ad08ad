"""Statistical checks of jaxwind's turbulent wind (issue 3; docs/MODEL.md section 3).

Generates ``--seeds`` turbines (one seed each) of ``--duration`` s at the control step 0.01 s for
each turbulence model, then prints a table of checks and writes ``wind_spectra.png``:

- variance: the seed-averaged sample variance against the exact discrete target
  (``expected_sample_variance``: the spectrum's bins as synthesised or filtered, sampled at the
  control step, minus the record's own mean), and the turbulence intensity against the IEC class
  formula ``sigma1 = Iref*(0.75 V + 5.6)``;
- spectrum: the seed-averaged Hann periodogram of each whole record (Welch with one segment)
  pooled in log-spaced bands over 0.002-1 Hz, each band inside the chi-square interval of its
  equivalent degrees of freedom (Bonferroni over the bands, family level 1e-3) around the
  reference: analytic Kaimal, analytic Kaimal times the disk coherence, or the filter's own
  discrete transfer function; the log-log slope over 0.1-1 Hz against the reference's;
- time scale: L/V against the time scale of a Kaimal form fitted to the averaged spectrum;
- marginal: skewness and kurtosis of all samples pooled;
- reproducibility: one turbine's series is bit-identical alone, in batches of 10 and 1,000,
  and in another chunk order;
- validation: bad inputs raise ValueError naming the field.

Run: ``python studies/wind_check.py --out DIR`` (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy import optimize, signal, stats  # noqa: E402

import jaxwind  # noqa: E402
from jaxwind import wind as W  # noqa: E402
from jaxwind.simulation import turbine_keys  # noqa: E402

DT = 0.01
BAND = (0.002, 1.0)
# equivalent-dof factor of a sum of adjacent Hann periodogram ordinates: 1 + 2 rho1^2 + 2 rho2^2
HANN_CORR = 1.0 + 2.0 * (4.0 / 9.0) + 2.0 * (1.0 / 36.0)


def generate(model, n, n_steps, dt=DT, seed=2024, ids=None):
    """Series ``(n, n_steps)`` of a zero-mean turbulence component, float64, as the engine sees it."""
    ids = np.arange(n) if ids is None else np.asarray(ids)
    keys, _ = turbine_keys(seed, ids)
    state = model.init(keys, len(ids), n_steps, dt, jnp.float64)

    def body(s, k):
        return model.sample(s, k, dt)

    run = jax.jit(lambda s: jax.lax.scan(body, s, jnp.arange(n_steps, dtype=jnp.int32))[1])
    return np.asarray(run(state)).T


def band_check(f, pbar, ref, n_seeds, n_bands=24, level=1e-3):
    """Pool ordinates in log bands; chi-square interval per band (Bonferroni)."""
    edges = np.geomspace(*BAND, n_bands + 1)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (f >= lo) & (f < hi)
        m = int(sel.sum())
        if m == 0:
            continue
        ratio = pbar[sel].sum() / ref[sel].sum()
        nu = 2.0 * n_seeds * m / (HANN_CORR if m > 2 else 1.0 + 2.0 * (4.0 / 9.0) * (m - 1) / m)
        p = level / (2 * n_bands)
        lo_q, hi_q = stats.chi2.ppf([p, 1 - p], nu) / nu
        rows.append((np.sqrt(lo * hi), m, ratio, lo_q, hi_q))
    rows = np.array(rows)
    inside = (rows[:, 2] >= rows[:, 3]) & (rows[:, 2] <= rows[:, 4])
    return rows, inside


def loglog_slope(f, p, lo=0.1, hi=1.0):
    sel = (f >= lo) & (f <= hi)
    return np.polyfit(np.log(f[sel]), np.log(p[sel]), 1)[0]


def fitted_time_scale(f, pbar):
    """Kaimal form 4 s2 T/(1 + 6 f T)^(5/3) fitted (log least squares) over the band: T (s)."""
    sel = (f >= BAND[0]) & (f <= BAND[1])
    ff, pp = f[sel], pbar[sel]

    def res(th):
        s2, t = np.exp(th)
        return np.log(4 * s2 * t) - 5.0 / 3.0 * np.log1p(6 * ff * t) - np.log(pp)

    sol = optimize.least_squares(res, np.log([1.0, 10.0]))
    return float(np.exp(sol.x[1]))


def check_model(name, model, mean_speed, sigma_class, n_seeds, duration, ref_kind, seed=2024):
    n_steps = int(round(duration / DT))
    t0 = time.time()
    x = generate(model, n_seeds, n_steps, seed=seed)
    gen_s = time.time() - t0
    var = x.var(axis=1)
    target = float(np.mean(model.expected_sample_variance(duration, DT)))
    f, p = signal.welch(x, fs=1.0 / DT, window="hann", nperseg=n_steps, detrend="constant", axis=-1)
    pbar = p.mean(0)
    if ref_kind == "own":
        ref = model.psd(f, DT)
    else:
        ref = model.psd(f)
    rows, inside = band_check(f, pbar, ref, n_seeds)
    slope, slope_ref = loglog_slope(f[1:], pbar[1:]), loglog_slope(f[1:], ref[1:])
    out = {
        "model": name,
        "var/target": float(var.mean() / target),
        "var scatter (std/mean)": float(var.std() / var.mean()),
        "TI": float(np.sqrt(var.mean()) / mean_speed),
        "TI class": float(sigma_class / mean_speed),
        "TI discrete": float(np.sqrt(target) / mean_speed),
        "bands inside": f"{int(inside.sum())}/{inside.size}",
        "band ratio range": (float(rows[:, 2].min()), float(rows[:, 2].max())),
        "slope": float(slope),
        "slope ref": float(slope_ref),
        "skew": float(stats.skew(x, axis=None)),
        "kurtosis": float(stats.kurtosis(x, axis=None, fisher=False)),
        "gen_s": gen_s,
    }
    if getattr(model, "rotor_average", False) is False and getattr(model, "shape", "kaimal") == "kaimal":
        out["T fit"] = fitted_time_scale(f, pbar)
        out["L/V"] = float(np.asarray(model.length_scale) / mean_speed)
    return out, (f, pbar, ref, rows, inside)


def bit_identity(model, n_steps=2000):
    ref = generate(model, 1, n_steps, ids=[5])[0]
    cases = {
        "batch 10": generate(model, 10, n_steps)[5],
        "batch 1000": generate(model, 1000, n_steps)[5],
        "chunk [3..8]": generate(model, 6, n_steps, ids=np.arange(3, 9))[2],
        "reversed [40..0]": generate(model, 41, n_steps, ids=np.arange(40, -1, -1))[35],
    }
    return all(np.array_equal(ref, v) for v in cases.values()), list(cases)


def validation_messages():
    cases = {
        "negative mean": lambda: W.turbulent_wind(-5.0, "A"),
        "TI <= 0": lambda: W.turbulent_wind(15.0, ti=0.0),
        "unknown class": lambda: W.turbulent_wind(15.0, "D"),
        "series too short": lambda: W.TimeSeriesWind(np.array([0.0, 100.0]), np.array([15.0, 16.0])).validate(600.0),
        "engine, negative sigma": lambda: jaxwind.simulate(jaxwind.IBC(), W.SumWind((jaxwind.ConstantWind(18.0),
                                                           W.KaimalTurbulence(18.0, -1.0))),
                                                           config=jaxwind.SimConfig(duration_s=1.0)),
    }
    out = {}
    for k, fn in cases.items():
        try:
            fn()
            out[k] = "NO ERROR"
        except ValueError as exc:
            out[k] = str(exc)
    return out


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    cols = 3
    nrow = -(-len(names) // cols)
    fig = plt.figure(figsize=(5.4 * cols, 5.4 * nrow), layout="constrained")
    subs = np.atleast_1d(fig.subfigures(nrow, cols)).ravel()
    for i, name in enumerate(names):
        f, pbar, ref, rows, inside = results[name]
        ax, axr = subs[i].subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.5]})
        sel = (f > 0) & (f <= 5.0)
        fc = rows[:, 0]
        refc = np.exp(np.interp(np.log(fc), np.log(f[1:]), np.log(ref[1:])))
        ax.loglog(f[sel], pbar[sel], color="0.65", lw=0.6, label="generated, mean of seeds")
        ax.loglog(f[sel], ref[sel], "k", lw=1.2, label="reference")
        ax.fill_between(fc, refc * rows[:, 3], refc * rows[:, 4], color="tab:blue", alpha=0.25,
                        label="chi-square band (band-pooled)")
        ax.plot(fc[inside], (refc * rows[:, 2])[inside], "o", ms=3.5, color="tab:blue", label="band-pooled estimate")
        ax.plot(fc[~inside], (refc * rows[:, 2])[~inside], "o", ms=4, color="tab:red", label="outside band")
        if "rotor" not in name:
            f53 = np.array([0.1, 1.0])
            ax.loglog(f53, 2.0 * refc[np.argmin(np.abs(fc - 0.1))] * (f53 / 0.1) ** (-5 / 3), "--",
                      color="tab:green", lw=1, label="slope -5/3")
        ax.axvspan(*BAND, color="yellow", alpha=0.08)
        ax.set_title(name, fontsize=10)
        ax.set_ylabel("PSD (m$^2$/s$^2$/Hz)")
        ax.grid(True, which="both", alpha=0.3)
        axr.fill_between(fc, rows[:, 3], rows[:, 4], color="tab:blue", alpha=0.25)
        axr.plot(fc, rows[:, 2], "o-", ms=3, lw=0.8, color="tab:blue")
        axr.plot(fc[~inside], rows[~inside, 2], "o", ms=4, color="tab:red")
        axr.axhline(1.0, color="k", lw=0.8)
        axr.set_xscale("log")
        axr.set_ylim(0.6, 1.5)
        axr.set_xlim(1.2e-3, 6.0)
        axr.set_ylabel("generated / ref")
        axr.set_xlabel("f (Hz)")
        axr.grid(True, which="both", alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7, loc="lower left")
    for sub in subs[len(names):]:
        sub.set_facecolor("none")
    fig.suptitle("jaxwind turbulent wind: seed-averaged spectra against their references (0.002-1 Hz shaded)")
    fig.savefig(path, dpi=100)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--mean", type=float, default=18.0, help="mean wind speed (m/s)")
    ap.add_argument("--turbulence", default="A", help="IEC class A, B or C")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    v = args.mean
    sigma = float(W.iec_sigma(v, args.turbulence))
    cls = args.turbulence

    def turb(**kw):  # the turbulence component of "mean + turbulence"
        return W.turbulent_wind(v, **kw).components[1]

    configs = {
        "spectral, random phase": (turb(turbulence=cls), "analytic"),
        "spectral, Gaussian": (turb(turbulence=cls, gaussian=True), "analytic"),
        "spectral, Gaussian, rotor-avg": (turb(turbulence=cls, gaussian=True, rotor_average=True), "analytic"),
        "filter, Kaimal fit": (turb(turbulence=cls, model="filter"), "own"),
        "filter, Kaimal fit, rotor-avg": (turb(turbulence=cls, model="filter", rotor_average=True), "own"),
        "filter, benchmark (L 600 m, TI 12 %)": (turb(ti=0.12, model="filter", filter_shape="benchmark"), "own"),
    }
    table, spectra = [], {}
    for i, (name, (model, kind)) in enumerate(configs.items()):
        s_class = sigma if "benchmark" not in name else 0.12 * v
        row, spec = check_model(name, model, v, s_class, args.seeds, args.duration, kind, seed=2024 + i)
        table.append(row)
        spectra[name] = spec

    # the continuous filters against the analytic spectra they approximate
    f = np.geomspace(*BAND, 400)
    kf = configs["filter, Kaimal fit"][0]
    kr = configs["filter, Kaimal fit, rotor-avg"][0]
    fit_err = float(np.max(np.abs(kf.continuous_psd(f) / W.kaimal_psd(f, v, sigma) - 1)))
    fit_err_rot = float(np.max(np.abs(kr.continuous_psd(f) / (W.kaimal_psd(f, v, sigma)
                                                               * W.disk_coherence(f, v)) - 1)))
    own_err = float(np.max(np.abs(kf.psd(f, DT) / kf.continuous_psd(f) - 1)))

    print(f"\njaxwind wind check: V = {v:g} m/s, class {args.turbulence} (sigma1 = {sigma:.3f} m/s), "
          f"L = {float(W.iec_length_scale()):.1f} m, {args.seeds} seeds x {args.duration:g} s at dt = {DT} s\n")
    hdr = (f"{'model':38s} {'var/target':>10s} {'z':>5s} {'var sd':>7s} {'TI':>7s} {'TI disc':>7s} {'TI IEC':>7s} "
           f"{'bands in':>8s} {'ratio min-max':>13s} {'slope':>6s} {'ref':>6s} {'T fit':>6s} {'L/V':>6s} "
           f"{'skew':>6s} {'kurt':>5s}")
    print(hdr)
    print("-" * len(hdr))
    for r in table:
        tf = f"{r['T fit']:6.2f}" if "T fit" in r else f"{'-':>6s}"
        lv = f"{r['L/V']:6.2f}" if "L/V" in r else f"{'-':>6s}"
        sd = r["var scatter (std/mean)"]
        z = (r["var/target"] - 1.0) / (sd / np.sqrt(args.seeds)) if sd > 1e-9 else 0.0
        print(f"{r['model']:38s} {r['var/target']:10.4f} {z:5.2f} {sd:7.3f} {r['TI']:7.4f} "
              f"{r['TI discrete']:7.4f} {r['TI class']:7.4f} {r['bands inside']:>8s} "
              f"{r['band ratio range'][0]:6.3f}-{r['band ratio range'][1]:5.3f} {r['slope']:6.3f} "
              f"{r['slope ref']:6.3f} {tf} {lv} {r['skew']:6.3f} {r['kurtosis']:5.2f}")
    print("\nvar/target: seed-averaged sample variance / exact discrete target (z: in standard errors of the mean; "
          "var sd: seed-to-seed scatter);\nTI: measured, TI disc: sqrt(discrete target)/V, TI IEC: sigma1/V; "
          "bands: 0.002-1 Hz inside chi-square intervals; slope over 0.1-1 Hz (ref: the reference's);\n"
          "T fit: time scale of a Kaimal form fitted to the averaged spectrum (s), against L/V (s).")
    print(f"\ncontinuous Kaimal filter fit vs analytic Kaimal over 0.002-1 Hz: max |error| {fit_err:.2%}")
    print("continuous rotor-averaged filter vs analytic Kaimal x gamma2 over 0.002-1 Hz: "
          f"max |error| {fit_err_rot:.2%}")
    print(f"discrete (ZOH, dt = 0.01 s) vs continuous Kaimal filter over 0.002-1 Hz: max |difference| {own_err:.2%}")

    print("\nbit-identical turbine 5 (alone vs batch 10, batch 1000, chunk [3..8], reversed [40..0]):")
    for name, (model, _) in configs.items():
        ok, _ = bit_identity(model)
        print(f"  {name:38s} {'yes' if ok else 'NO'}")

    print("\nvalidation:")
    for k, msg in validation_messages().items():
        print(f"  {k:24s} ValueError: {msg}")

    png = args.out / "wind_spectra.png"
    plot(spectra, png)
    print(f"\nwrote {png}")


if __name__ == "__main__":
    main()
