"""The unknown control direction as a Monte Carlo: does the Nussbaum gain find a reversed sign, and keep it?

    python studies/control_direction.py --out studies/results/control_direction
    python studies/control_direction.py --tables-only      # shares and summary from the stored runs

The scenario of the paper reproduction's findings section 6, over many winds and seeds: the rotor's
Cp mirrored about the 18 m/s trim pitch ``b0`` (``Cp_rev(lam, beta) = Cp(lam, 2*b0 - beta)``, so
``dTa/dbeta > 0``: more pitch speeds the rotor up, the reverse of the benchmark's direction, which
every controller's sign assumes), and as a control the same runs on the rotor as designed. The
controllers: the adaptive PID in the paper's form and in its variant ``antiwindup+xi-deadzone``
(their defaults, ``flag_sign_reversal=False``: a sign change of the Nussbaum gain is the search here,
not a failure), and the paper's fixed-gain IBC (``IBC.paper()``, which has no means to find the
sign), and the same IBC with the correct sign for the reversed rotor (``IBC.paper(direction=-1)``: what
knowing the direction buys) as the references. A third scenario is the realistic form of an unknown
direction: the rotor as designed with the pitch drive's polarity reversed from ``POLARITY_ONSET_S`` to the
end of the run (the ``pitch_drive_polarity`` fault, about each turbine's trim pitch, so the command does not
jump at the onset). Two pitch actuators: the benchmark's 8 deg/s rate limit and a fast one of
100 deg/s (the rate with which the reproduction's fast-search design found the sign); the natural
frequency stays the benchmark's 11.11 rad/s.

The theory's claim is about where the search ends: per adaptive run, ``crossings`` is the number of zeros of
``N`` that ``xi`` passed (``xi`` only grows; ``N = xi**2 cos(xi)`` has its zeros at ``pi/2 + k pi``) and
``final_sign`` the sign of ``N`` at the end; ``right_sign_at_end`` says whether it is the sign the rotor
needs (+1 as designed, -1 reversed or after the polarity fault).

Each sample is one turbine id (its own IEC class B rotor-effective turbulent wind and its own sensor
noise, common to every controller, direction and actuator) with a mean wind uniform in
[``WIND_LOW``, ``WIND_HIGH``] m/s, where both rotors have full-load operating points inside the mirrored
table. A run starts at the trim of its initial wind (the benchmark's trim, its pitch mirrored for the
reversed rotor: the same operating point, up to the table's interpolation), noise on, float32, ``--duration`` s
(default 1,800: the time scale of the adaptive law's drift; 3,600 s doubles the cost).

**Regulated** (``regulated``): the run is not flagged (no over-speed beyond 2x rated, no stall, no
non-finite state) and over the last ``WINDOW_S`` s of the run the generator speed stays within
+/- ``BAND`` (10 %) of rated at every control step (``max_overspeed <= 0.10`` and
``min_speed_ratio >= 0.90`` over that window). The share regulated is given with its 95 % Wilson
interval per controller, direction and actuator.

Writes into ``--out``: ``runs.parquet`` (one row per run: every input and figure), ``shares.csv``
(the shares with intervals), ``summary.md`` and ``meta.json`` (sizes, wall time).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from jaxwind.analysis import wilson_interval

from _common import markdown_table, write_runs

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "control_direction"
WIND_LOW, WIND_HIGH = 15.0, 22.0  # m/s, mean wind of a sample
TURBULENCE = "B"
REFERENCE_WIND = 18.0  # m/s: Cp is mirrored about this wind's trim pitch
BAND = 0.10  # the band of the generator speed around rated (fraction of rated)
WINDOW_S = 200.0  # s: the window at the end of the run in which the speed must stay in the band
RATES = (8.0, 100.0)  # deg/s: the benchmark's actuator and a fast one
DIRECTIONS = ("as designed", "reversed", "polarity fault")
POLARITY_ONSET_S = 1200.0  # s: the pitch drive's polarity reverses here, to the end of the run
CONTROLLERS = ("adaptive-pid (paper)", "adaptive-pid (antiwindup+xi-deadzone)", "ibc (paper, fixed gains)",
               "ibc (paper, correct sign)")
#: past this xi float32 spaces xi by about 1 rad (2^-23 of 1e7): the sign of N(xi) it computes there is noise
XI_FLOAT32_LIMIT = 1e7
#: the sign of N(xi) that each scenario needs at the end of the run
NEEDED_SIGN = {"as designed": 1.0, "reversed": -1.0, "polarity fault": -1.0}


def make_controller(label):
    from jaxwind.controllers import IBC, AdaptivePID

    if label == "adaptive-pid (paper)":
        return AdaptivePID(flag_sign_reversal=False)
    if label == "adaptive-pid (antiwindup+xi-deadzone)":
        return AdaptivePID.variant("antiwindup+xi-deadzone", flag_sign_reversal=False)
    if label == "ibc (paper, fixed gains)":
        return IBC.paper()  # no gain schedule: the mirrored rotor has dTa/dbeta > 0
    if label == "ibc (paper, correct sign)":
        return IBC.paper(direction=-1)  # the sign of the reversed rotor, known
    raise ValueError(f"unknown controller {label!r}; one of {CONTROLLERS}")


def table_params(params, b0, mirrored):
    """``params`` with the formula rotor as a table on tsr 2-14 and pitch -2 to 40 deg (the
    benchmark's lower limit to past every full-load trim), floored at 0: mirrored about ``b0`` (deg),
    the formula at ``clip(2*b0 - beta, 0, 90)`` (the reproduction's ``reversed_direction``), or as
    designed, the formula at ``max(beta, 0)`` (the ``FormulaRotor``'s guard). Both directions thus run
    the same bilinear table of the same formula (and one compiled program)."""
    from jaxwind.aerodynamics import cp_formula, make_table_rotor

    tsr = np.linspace(2.0, 14.0, 121)
    pitch = np.linspace(-2.0, 40.0, 211)
    lam, beta = np.meshgrid(tsr, pitch, indexing="ij")
    src = np.clip(2 * b0 - beta, 0, 90) if mirrored else np.maximum(beta, 0.0)
    cp = np.maximum(cp_formula(lam, src, np), 0)
    return params._replace(rotor=make_table_rotor(tsr, pitch, cp, source="formula rotor table"))


def samples(n, seed=0):
    """The sample table: ``sample``, ``turbine_id`` (its wind and noise), ``wind_speed`` (mean, m/s)."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame({"sample": np.arange(n), "turbine_id": np.arange(n),
                         "wind_speed": rng.uniform(WIND_LOW, WIND_HIGH, n)})


def regulated(df, band=BAND):
    """True where a run regulated: not flagged, and the generator speed within +/- ``band`` of rated
    over the evaluation window (the last ``WINDOW_S`` s): ``max_overspeed <= band`` and
    ``min_speed_ratio >= 1 - band`` (NaN figures, as a flagged run has, count as not regulated)."""
    ok = ~df["flagged"].astype(bool).to_numpy()
    over = df["max_overspeed"].to_numpy(float)
    under = df["min_speed_ratio"].to_numpy(float)
    with np.errstate(invalid="ignore"):
        return ok & (over <= band) & (under >= 1.0 - band)


def nussbaum_crossings(xi0, xi_final):
    """The zeros of ``N = xi**2 cos(xi)`` (at ``pi/2 + k pi``) between ``xi0`` and ``xi_final`` (``xi`` only grows)."""
    z = lambda x: np.floor((np.asarray(x, float) - 0.5 * np.pi) / np.pi)  # noqa: E731
    return np.maximum(z(xi_final) - z(xi0), 0).astype(int)


def share_table(df):
    """Per controller, direction and actuator rate: runs, regulated, share with its 95 % Wilson
    interval, flagged runs, and (adaptive PID) the runs that ended with N(xi) < 0 (the sign found)."""
    rows = []
    df = df.assign(_reg=regulated(df))
    for (ctrl, direction, rate), g in df.groupby(["controller", "direction", "rate_max_deg_s"], sort=False):
        k, n = int(g._reg.sum()), len(g)
        lo, hi = wilson_interval(k, n)
        neg = g["nussbaum_gain_final"].to_numpy(float) < 0 if "nussbaum_gain_final" in g else np.zeros(n, bool)
        rows.append({"controller": ctrl, "direction": direction, "rate limit (deg/s)": float(rate), "runs": n,
                     "regulated": k, "share": k / n, "ci_low": float(lo), "ci_high": float(hi),
                     "flagged": int(g.flagged.astype(bool).sum()),
                     "under-speed (not flagged)": int(np.sum(~g.flagged.astype(bool).to_numpy()
                                                             & (g.min_speed_ratio.to_numpy(float) < 1.0 - BAND))),
                     "N(xi) < 0 at the end": int(np.sum(neg)) if "nussbaum_gain_final" in g and g.nussbaum_gain_final.notna().any()
                     else -1,
                     **_search_columns(g)})
    return pd.DataFrame(rows)


def _search_columns(g):
    """The search of N in a group of adaptive runs: crossings (median, max, runs with more than 2) and the
    regulated runs whose final sign is the wrong one; -1 for a controller without N."""
    keys = ("crossings median", "crossings max", "runs > 2 crossings", "regulated > 2 crossings",
            "wrong sign at the end", "regulated, wrong sign at the end", "xi beyond float32")
    if "crossings" not in g or not g.crossings.notna().any():
        return dict.fromkeys(keys, -1)
    c = g.crossings.to_numpy(float)
    wrong = g.final_sign.to_numpy(float) != NEEDED_SIGN[g.direction.iloc[0]]
    xi_f = 30 * np.pi + g.xi_drift_final.to_numpy(float)
    return dict(zip(keys, (float(np.median(c)), int(np.max(c)), int(np.sum(c > 2)), int(np.sum((c > 2) & g._reg)),
                           int(np.sum(wrong)), int(np.sum(wrong & g._reg)), int(np.sum(xi_f > XI_FLOAT32_LIMIT)))))


def run(n, duration, seed=0, progress=print):
    """Every (controller, direction, actuator) over the ``n`` samples; the per-run table."""
    import jaxwind as jw
    from jaxwind.simulation import prepare

    tab = samples(n, seed)
    p = jw.default_params()
    b0 = float(jw.trim_rated(p, np.array([REFERENCE_WIND])).pitch_deg[0])
    wind = jw.turbulent_wind(tab.wind_speed.to_numpy(), TURBULENCE, rotor_average=True)
    cfg = jw.SimConfig(duration_s=duration, eval_start_s=duration - WINDOW_S, noise=True)
    ids = tab.turbine_id.to_numpy()
    # the benchmark's trim at each turbine's initial wind; the mirrored rotor's is the same point, pitch mirrored
    trim = prepare(jw.IBC(), wind, config=cfg, turbine_ids=ids).trim.state
    rotors = {"as designed": (table_params(p, b0, False), trim),
              "reversed": (table_params(p, b0, True), trim._replace(pitch_deg=2 * b0 - np.asarray(trim.pitch_deg)))}
    rotors["polarity fault"] = rotors["as designed"]
    n = len(tab)
    faults = {d: None for d in DIRECTIONS}
    faults["polarity fault"] = jw.faults.faults_from_columns(
        {"pitch_drive_polarity": np.full(n, -1.0), "pitch_drive_polarity_pivot_deg": np.asarray(trim.pitch_deg, float),
         "pitch_drive_polarity_onset_s": np.full(n, POLARITY_ONSET_S),
         "pitch_drive_polarity_duration_s": np.full(n, 1e7)}, n)
    rows = []
    for label in CONTROLLERS:  # one compiled program per controller, reused for every direction and rate
        for direction in DIRECTIONS:
            base, state = rotors[direction]
            for rate in RATES:
                params = jw.replace_params(base, {"pitch.rate_max_deg": rate})
                t0 = time.time()
                r = jw.simulate(make_controller(label), wind, params=params, config=cfg, initial_state=state,
                                turbine_ids=ids, faults=faults[direction])
                m = r.metrics
                part = tab.assign(controller=label, direction=direction, rate_max_deg_s=rate,
                                  initial_pitch_deg=np.asarray(state.pitch_deg, float),
                                  flagged=np.asarray(m["flagged"], bool),
                                  flag_code=np.asarray(m["flag_code"], np.int16),
                                  flag_time_s=np.asarray(m["flag_time_s"], float),
                                  max_overspeed=np.asarray(m["max_overspeed"], float),
                                  min_speed_ratio=np.asarray(m["min_speed_ratio"], float),
                                  gen_speed_rms_error=np.asarray(m["gen_speed_rms_error"], float),
                                  final_rotor_speed_error=np.asarray(r.final_state.rotor_speed, float)
                                  - p.rated_rotor_speed,
                                  pitch_travel_deg=np.asarray(m["pitch_travel_deg"], float),
                                  time_at_rate_limit_s=np.asarray(m["time_at_rate_limit_s"], float))
                if "xi_final" in m:
                    c = make_controller(label)
                    part["xi_drift_final"] = np.asarray(m["xi_final"], float) - c.xi0
                    part["nussbaum_gain_final"] = np.asarray(m["nussbaum_gain_final"], float)
                part["regulated"] = regulated(part)
                rows.append(part)
                progress(f"  {direction:12s} {rate:5.0f} deg/s  {label:40s} regulated {part.regulated.mean():6.1%}"
                         f"  flagged {part.flagged.mean():6.1%}  ({time.time() - t0:.0f} s)")
    return derive(pd.concat(rows, ignore_index=True))


def derive(df):
    """The search's columns of the adaptive runs from their ``xi_drift_final`` and ``nussbaum_gain_final``:
    ``crossings`` (``nussbaum_crossings``), ``final_sign`` (of N) and ``right_sign_at_end`` (1/0; NaN for the
    controllers without N, a float column so that the stored table keeps it numeric)."""
    df = df.copy()
    if "xi_drift_final" not in df:
        return df
    from jaxwind.controllers import AdaptivePID

    xi0 = float(AdaptivePID().xi0)  # the default xi0 of every adaptive controller of the study (make_controller)
    has = df.xi_drift_final.notna().to_numpy()
    cross = np.full(len(df), np.nan)
    cross[has] = nussbaum_crossings(xi0, xi0 + df.xi_drift_final.to_numpy(float)[has])
    df["crossings"] = cross
    df["final_sign"] = np.where(has, np.sign(df.nussbaum_gain_final.to_numpy(float)), np.nan)
    need = df.direction.map(NEEDED_SIGN).to_numpy(float)
    df["right_sign_at_end"] = np.where(has, (df.final_sign.to_numpy() == need).astype(float), np.nan)
    return df


def summary(df, meta):
    sh = share_table(df)
    show = sh.assign(**{"share (95 % CI)": [f"{s:.1%} ({lo:.1%}-{hi:.1%})" for s, lo, hi in
                                           zip(sh.share, sh.ci_low, sh.ci_high)]})
    show["N(xi) < 0 at the end"] = show["N(xi) < 0 at the end"].map(lambda v: "" if v < 0 else str(v))
    cols = ["controller", "direction", "rate limit (deg/s)", "runs", "regulated", "share (95 % CI)", "flagged",
            "under-speed (not flagged)", "N(xi) < 0 at the end", "crossings median", "runs > 2 crossings",
            "wrong sign at the end"]
    return "\n".join([
        "# The unknown control direction: share of runs regulated", "",
        f"`python studies/control_direction.py`: {meta['samples']} samples (mean wind U({WIND_LOW:g}, {WIND_HIGH:g}) "
        f"m/s, IEC class {TURBULENCE}, one wind and noise seed each) x {len(CONTROLLERS)} controllers x "
        f"{len(DIRECTIONS)} directions x {len(RATES)} actuators = {len(df):,} runs of {meta['duration_s']:g} s, "
        f"{meta['wall_s']:.0f} s wall on the shared 2-core machine.", "",
        f"Regulated: not flagged and the generator speed within +/- {BAND:.0%} of rated over the last "
        f"{WINDOW_S:g} s. Reversed: Cp mirrored about the {REFERENCE_WIND:g} m/s trim pitch.", "",
        markdown_table(show[cols]), ""])


def readme_section(results_dir: Path) -> str:
    """The README's section text, from ``runs.parquet`` and ``meta.json`` in ``results_dir`` only."""
    df = pd.read_parquet(Path(results_dir) / "runs.parquet")
    meta = json.loads((Path(results_dir) / "meta.json").read_text())
    sh = share_table(df).set_index(["controller", "direction", "rate limit (deg/s)"])
    directions = [d for d in DIRECTIONS if d in set(df.direction)]

    def s(ctrl, direction, rate):
        r = sh.loc[(ctrl, direction, float(rate))]
        return f"{r.share:.0%} ({r.ci_low:.0%}-{r.ci_high:.0%})"

    rows = []
    for ctrl in CONTROLLERS:
        row = {"controller": ctrl}
        for direction in directions:
            for rate in RATES:
                row[f"{direction}, {rate:g} deg/s"] = s(ctrl, direction, rate)
        rows.append(row)
    search = []
    for ctrl in CONTROLLERS[:2]:
        for direction in directions:
            for rate in RATES:
                r = sh.loc[(ctrl, direction, float(rate))]
                search.append({"controller": ctrl, "scenario": direction, "rate (deg/s)": f"{rate:g}",
                               "regulated": int(r.regulated), "crossings of N, median": f"{r['crossings median']:g}",
                               "max": int(r["crossings max"]), "runs > 2 crossings": int(r["runs > 2 crossings"]),
                               "regulated with > 2": int(r["regulated > 2 crossings"]),
                               "wrong sign at the end": int(r["wrong sign at the end"]),
                               "regulated, wrong sign": int(r["regulated, wrong sign at the end"]),
                               "xi > 1e7": int(r["xi beyond float32"])})
    n = int(meta["samples"])
    from jaxwind.analysis import flag_cause

    codes = sorted(set(df.loc[df.flagged.astype(bool), "flag_code"].astype(int)))
    causes = ("The flagged runs were flagged for " + " or ".join(flag_cause(c) for c in codes)) if codes else \
        "No run was flagged"
    paper, variant, ibc, ibc_rev = CONTROLLERS
    fast = RATES[-1]
    text = [
        "`python studies/control_direction.py --out studies/results/control_direction` "
        f"({meta['wall_s'] / 60:.0f} min on the shared 2-core machine, load average 8-13 from the other agents' studies and tests beside it; "
        "[summary](studies/results/control_direction/summary.md), per-run table `runs.parquet`) runs the "
        "scenario of the paper reproduction's findings section 6 as a Monte Carlo at the time scale of the adaptive "
        f"law's drift: {meta['duration_s']:g} s from the trim. Three scenarios: the rotor's Cp mirrored about the "
        f"{REFERENCE_WIND:g} m/s trim pitch (`dTa/dbeta > 0`, the reverse of the direction every controller assumes), "
        "the rotor as designed, and the rotor as designed with the pitch drive's polarity reversed from "
        f"{POLARITY_ONSET_S:g} s to the end (`pitch_drive_polarity = -1` about each turbine's trim pitch: a direction "
        "that reverses mid-run, the realistic form of an unknown direction in this plant). "
        f"{n} samples, each its own IEC class {TURBULENCE} turbulent wind (mean uniform in {WIND_LOW:g}-{WIND_HIGH:g} "
        "m/s) and sensor-noise seed; the adaptive PID in its paper form and in its variant `antiwindup+xi-deadzone` "
        "(defaults; a sign change of N is the search here, not a failure), the paper's fixed-gain IBC, and the same IBC "
        "with the correct sign for the reversed rotor (`IBC.paper(direction=-1)`) as the reference of what knowing "
        f"the direction buys; the benchmark's {RATES[0]:g} deg/s pitch actuator and a fast one of {fast:g} deg/s. A run "
        f"*regulated* when it was not flagged and its generator speed stayed within +/- {BAND:.0%} of rated over the "
        f"last {WINDOW_S:g} s. Share regulated (95 % Wilson interval):", "",
        markdown_table(pd.DataFrame(rows)), "",
        "What the theory means by finding the direction is that `xi` stops in a lobe of N of the right sign. Per "
        "adaptive run, the zeros of N that `xi` passed (`crossings`; N = xi^2 cos(xi) changes sign at each) and whether "
        "N ended with the sign the rotor needs; `xi > 1e7` counts the runs whose `xi` ran past where float32 "
        "spaces it by about 1 rad, so that the sign of N computed there is noise (the run regulates, or not, on a "
        "gain that no longer means anything):", "",
        markdown_table(pd.DataFrame(search)), "",
        f"With the direction reversed the correct-sign IBC regulated in {s(ibc_rev, 'reversed', RATES[0])} of the runs "
        f"({RATES[0]:g} deg/s), the paper form in {s(paper, 'reversed', RATES[0])} and {s(paper, 'reversed', fast)} "
        f"({RATES[0]:g} and {fast:g} deg/s), the variant in {s(variant, 'reversed', RATES[0])} and "
        f"{s(variant, 'reversed', fast)}, and the fixed-gain IBC of the wrong sign in {s(ibc, 'reversed', RATES[0])}. "
        + (f"After the mid-run polarity fault: the correct-sign IBC {s(ibc_rev, 'polarity fault', RATES[0])}, the paper "
           f"form {s(paper, 'polarity fault', RATES[0])} and {s(paper, 'polarity fault', fast)}, the variant "
           f"{s(variant, 'polarity fault', RATES[0])} and {s(variant, 'polarity fault', fast)}. "
           if "polarity fault" in directions else "")
        + causes + ".",
    ]
    r = sh.loc[(paper, "reversed", float(fast))]
    if int(r.regulated) > 0:
        text[-1] += (f" Of the paper form's {int(r.regulated)} regulated reversed runs at {fast:g} deg/s, "
                     f"{int(r['regulated > 2 crossings'])} passed more than two zeros of N and "
                     f"{int(r['regulated, wrong sign at the end'])} ended with the wrong sign: regulation there is mostly "
                     "not the Nussbaum search ending in the lobe of the right sign, as the theory means it.")
    return "\n".join(text) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--samples", type=int, default=200, help="winds and seeds (default 200)")
    ap.add_argument("--duration", type=float, default=1800.0, help="horizon, s (default 1,800)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the mean winds")
    ap.add_argument("--devices", type=int, default=1, help="JAX CPU devices to shard over")
    ap.add_argument("--tables-only", action="store_true", help="rewrite shares and summary from the stored runs")
    args = ap.parse_args(argv)
    if args.tables_only:
        df = derive(pd.read_parquet(args.out / "runs.parquet"))
        write_runs(df, args.out / "runs.parquet")
        meta = json.loads((args.out / "meta.json").read_text())
        share_table(df).to_csv(args.out / "shares.csv", index=False)
        (args.out / "summary.md").write_text(summary(df, meta))
        print(summary(df, meta))
        return
    if args.duration <= max(WINDOW_S, POLARITY_ONSET_S + WINDOW_S):
        ap.error(f"--duration must exceed the polarity fault's onset {POLARITY_ONSET_S:g} s plus the {WINDOW_S:g} s "
                 f"evaluation window, got {args.duration:g}")
    if args.devices > 1:
        import jaxwind

        jaxwind.use_cpu_devices(args.devices)
    t0 = time.time()
    df = run(args.samples, args.duration, args.seed)
    wall = time.time() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    write_runs(df, args.out / "runs.parquet")
    meta = {"samples": args.samples, "duration_s": args.duration, "seed": args.seed, "wall_s": wall,
            "runs": len(df), "band": BAND, "window_s": WINDOW_S, "rates_deg_s": list(RATES)}
    (args.out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    share_table(df).to_csv(args.out / "shares.csv", index=False)
    text = summary(df, meta)
    (args.out / "summary.md").write_text(text)
    print(text)
    print(f"wrote {args.out} in {wall:.0f} s")


if __name__ == "__main__":
    main()
