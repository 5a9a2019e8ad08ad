"""How the AdaptivePID defaults were chosen, on the credible baseline (docs/MODEL.md 4.2).

    python studies/design_defaults.py --out studies/results/design_defaults [--quick]

The design values of the paper's law are missing, so a study chooses them. Every design runs on
the credible baseline turbine (the default torque controller; the baseline IBC is the reference)
in six turbulent winds from below rated to cut-out (mean 11, 13, 15, 18, 21, 25 m/s with IEC classes
A, B, C, A, B, C, rotor-effective, one realisation each), in the paper's four scenarios (normal and
the three fault scenarios of docs/MODEL.md section 2), 3,600 s each, sensor noise on, float32. The
same winds and sensor noise for every design and the IBC (common random numbers).

Designs: the four variants of the law (``paper``, ``antiwindup``, ``xi-deadzone`` with a dead-zone
of ``|Z| <= 40/kd0``, the Z of a 40 deg steady pitch, and both) x ``xi0`` on four lobes of ``N`` (30,
50, 80, 120 pi: the higher the lobe, the slower the drift ``dxi = beta**2/(kd0*N(xi0))``) x ``lam``
(0.5, 1, 2) x ``kd0 = lD0*N(xi0)`` (25, 50, 100, 200 deg/(rad/s^2): a first run of this study with
100-800 found every kd0 >= 200 to leave the tower mode negatively damped near rated, -0.01 to -0.04,
through the derivative term); ``sigma0 = 1``, ``sigma1 = 1e-5``, a 0.05 s
filter on ``e``, the generator-speed source (the choices of the earlier study, whose reasons
stand: the rotor-speed sensor's noise makes every design run away).

Per design:

- ``score``: the mean over the six winds of ``(C1/C1_IBC + C2/C2_IBC + C3/C3_IBC)/3`` in the normal
  scenario (1 = the IBC; lower is better);
- feasibility: (i) no flagged run in any wind and scenario (a sign reversal of the Nussbaum gain, a
  stall, an over-speed), (ii) a drift margin (the time until ``xi`` leaves its lobe of ``N``,
  ``xi_drift_margin_s``) of at least 24 h in every run, (iii) every closed-loop mode damped at the
  trims of 13, 15, 18, 21 and 25 m/s (``jaxwind.modes``), but the neutral drift mode of ``xi``;
- ``full-load feasible``: the same on the winds of 18 m/s and above only (the paper's setting).

The paper's law stays the default of ``jaxwind.AdaptivePID``. Its design values are the best
full-load-feasible paper-form design if there is one; where there is none, they are those of the
best feasible design of any variant, so that the paper's law and its variants differ only by the
law. ``AdaptivePID.variant(name)`` applies the same design values (``jaxwind.controllers``). Writes
``designs.csv`` and ``results.md`` (``--report-only`` rewrites ``results.md`` from ``designs.csv``).
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import jaxwind as jw  # noqa: E402
from jaxwind.controllers import ADAPTIVE_VARIANTS, AdaptivePID, nussbaum  # noqa: E402
from jaxwind.mfo import criteria_score  # noqa: E402
from jaxwind.modes import closed_loop_jacobians, discrete_modes  # noqa: E402

from _common import markdown_table, write_runs  # noqa: E402

WINDS = ((11.0, "A"), (13.0, "B"), (15.0, "C"), (18.0, "A"), (21.0, "B"), (25.0, "C"))
SCENARIOS = ("none", "dynamic-change", "bias-pw", "effectiveness-hl")
GRID = dict(xi0=(30 * np.pi, 50 * np.pi, 80 * np.pi, 120 * np.pi), lam=(0.5, 1.0, 2.0), kd0=(25.0, 50.0, 100.0, 200.0))
#: The dead-zone of the xi-deadzone variants, as a steady pitch: |Z| <= DEADZONE_PITCH_DEG/kd0 is the
#: Z that holds a pitch of that many degrees, above the trim pitch of any full-load wind (29 deg at 25 m/s).
DEADZONE_PITCH_DEG = 40.0
FIXED = dict(sigma0=1.0, sigma1=1e-5, filter_tau_s=0.05, accel_filter_tau_s=0.0)
LINEAR_WINDS = (13.0, 15.0, 18.0, 21.0, 25.0)
MARGIN_S = 86_400.0  # 24 h
KEY = 2018
#: the per-run figures stored in runs.parquet (one row per design, scenario and wind; the IBC's too)
RUN_FIGURES = ("C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "time_at_rate_limit_s", "xi_drift_margin_s",
               "flagged", "flag_code")
RUNS: list = []


def run_rows(m, designs, label, variant):
    """The per-run table of one batch (design-major, then scenario, then wind), as a DataFrame."""
    nw, ns = len(WINDS), len(SCENARIOS)
    n = len(designs) * ns * nw
    df = pd.DataFrame({"controller": label, "variant": variant,
                       "scenario": np.tile(np.repeat(SCENARIOS, nw), len(designs)),
                       "wind_speed": np.tile([w for w, _ in WINDS], len(designs) * ns),
                       "turbulence": np.tile([c for _, c in WINDS], len(designs) * ns)})
    for k in ("xi0", "lam", "kd0"):
        df[k] = np.repeat([d.get(k, np.nan) for d in designs], ns * nw).astype(float)
    for k in RUN_FIGURES:
        if k in m:
            df[k] = np.asarray(m[k]).reshape(n)
    return df


def wind_batch(reps):
    """The six winds, each repeated ``reps`` times (turbine ids = the wind's index: the same wind and
    sensor noise wherever it appears)."""
    v = np.array([w for w, _ in WINDS])
    ti = np.array([float(jw.iec_sigma(w, c) / w) for w, c in WINDS])
    ids = np.arange(len(WINDS))
    return (jw.turbulent_wind(np.tile(v, reps), ti=np.tile(ti, reps), rotor_average=True), np.tile(ids, reps))


def controller(rows, variant, repeat=1):
    col = lambda key: np.repeat(np.array([r[key] for r in rows], float), repeat)  # noqa: E731
    opts = {"antiwindup": "antiwindup" in variant}
    if "xi-deadzone" in variant:
        opts["xi_deadzone"] = DEADZONE_PITCH_DEG / col("kd0")
    return AdaptivePID(lam=col("lam"), lD0=col("kd0") / nussbaum(col("xi0")), xi0=col("xi0"), diagnostics=False,
                       **{k: v for k, v in FIXED.items()}, **opts)


def linear_screen(rows, variant):
    """The least damping ratio of any closed-loop mode over ``LINEAR_WINDS``, per design, leaving out
    the neutral mode of ``xi`` (its slow drift, which the drift margin judges; inside the dead-zone it
    is a pure integrator)."""
    m = len(LINEAR_WINDS)
    ctrl = controller(rows, variant, repeat=m)
    winds = np.tile(np.array(LINEAR_WINDS), len(rows))
    a, names, _ = closed_loop_jacobians(ctrl, winds)

    def least(i):
        t = discrete_modes(a[i], 0.01, names)
        return t[t.dominant_state != "pitch_ctrl.xi_offset"].damping_ratio.min()

    worst = np.array([least(i) for i in range(len(winds))])
    return worst.reshape(len(rows), m).min(axis=1)


def simulate(rows, variant, duration, ibc):
    """Every design of ``rows`` on every wind and scenario: one batch (design-major, then scenario,
    then wind). Returns one record per design."""
    nw, ns = len(WINDS), len(SCENARIOS)
    wind, ids = wind_batch(len(rows) * ns)
    faults = jw.stack_faults([jw.paper_faults(s) for s in SCENARIOS for _ in range(nw)] * len(rows))
    cfg = jw.SimConfig(duration_s=duration, noise=True, dtype="float32")
    res = jw.simulate(controller(rows, variant, repeat=ns * nw), wind, faults=faults, config=cfg, key=KEY,
                      turbine_ids=ids)
    m = res.metrics
    RUNS.append(run_rows(m, rows, "adaptive-pid", variant))
    shape = (len(rows), ns, nw)
    flagged = m["flagged"].reshape(shape)
    codes = m["flag_code"].reshape(shape)
    margin = m["xi_drift_margin_s"].reshape(shape)
    ref = {k: np.tile(ibc[k], len(rows)) for k in ("C1", "C2", "C3")}
    normal = {k: m[k].reshape(shape)[:, 0, :].ravel() for k in ("C1", "C2", "C3")}
    score = criteria_score({**normal, "flagged": flagged[:, 0, :].ravel()}, ref).reshape(len(rows), nw)
    full = np.array([w >= 18.0 for w, _ in WINDS])
    out = []
    for j, r in enumerate(rows):
        causes = {c: int(np.sum(codes[j] == c)) for c in (2, 5, 6, 7)}
        rec = {**r, "variant": variant,
               "score": float(np.mean(score[j])), "score_full_load": float(np.mean(score[j][full])),
               "n_flagged": int(flagged[j].sum()), "flagged_full_load": int(flagged[j][:, full].sum()),
               "sign_reversals": causes[6], "stalls": causes[5], "over_speeds": causes[2],
               "min_margin_h": float(np.nanmin(margin[j])) / 3600.0,
               "min_margin_full_load_h": float(np.nanmin(margin[j][:, full])) / 3600.0}
        for k in ("C1", "C2", "C3", "gen_speed_rms_error", "time_at_rate_limit_s"):
            vals = m[k].reshape(shape)[j, 0]
            rec[k] = float(np.mean(vals)) if np.all(np.isfinite(vals)) else np.nan
        out.append(rec)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("studies/results/design_defaults"))
    ap.add_argument("--duration", type=float, default=3600.0, help="horizon per run, s (default 3600)")
    ap.add_argument("--quick", action="store_true", help="a small grid and 600 s (a smoke test)")
    ap.add_argument("--report-only", action="store_true", help="rewrite results.md from designs.csv")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.report_only:
        import json

        meta = json.loads((args.out / "run.json").read_text())
        args.duration = meta["duration"]
        (args.out / "results.md").write_text(report(pd.read_csv(args.out / "designs.csv"), meta["ibc_C1"], args,
                                                    meta["wall_s"]))
        print(f"rewrote {args.out}/results.md")
        return
    grid = dict(GRID)
    if args.quick:
        grid = dict(xi0=(50 * np.pi,), lam=(0.5,), kd0=(100.0,))
        args.duration = min(args.duration, 600.0)
    t0 = time.time()
    nw = len(WINDS)
    wind, ids = wind_batch(1)
    cfg = jw.SimConfig(duration_s=args.duration, noise=True, dtype="float32")
    ibc_run = jw.simulate(jw.IBC(), wind, config=cfg, key=KEY, turbine_ids=ids)
    ibc = {k: ibc_run.metrics[k] for k in ("C1", "C2", "C3")}
    if ibc_run.metrics["flagged"].any():
        raise RuntimeError("the reference IBC was flagged")
    print(f"IBC on the six winds: C1 {np.round(ibc['C1'], 5).tolist()}; {time.time() - t0:.0f} s")
    rows = [dict(zip(grid, v)) for v in itertools.product(*grid.values())]
    records = []
    for variant in ADAPTIVE_VARIANTS:
        t1 = time.time()
        worst = linear_screen(rows, variant)
        recs = simulate(rows, variant, args.duration, ibc)
        for rec, w in zip(recs, worst):
            rec["min_damping"] = float(w)
            rec["linear_ok"] = bool(w > 0)
            rec["feasible"] = bool(rec["linear_ok"] and rec["n_flagged"] == 0 and rec["min_margin_h"] >= MARGIN_S / 3600)
            rec["feasible_full_load"] = bool(rec["linear_ok"] and rec["flagged_full_load"] == 0
                                             and rec["min_margin_full_load_h"] >= MARGIN_S / 3600)
        records += recs
        print(f"  {variant}: {len(rows)} designs, {sum(r['feasible'] for r in recs)} feasible, "
              f"{sum(r['feasible_full_load'] for r in recs)} in full load; {time.time() - t1:.0f} s")
    df = pd.DataFrame(records)
    df["lD0"] = df.kd0 / nussbaum(df.xi0.to_numpy())
    df["xi0_pi"] = df.xi0 / np.pi
    df.to_csv(args.out / "designs.csv", index=False)
    # the IBC on the six winds in the four scenarios (the reference is its normal scenario)
    ibc_wind, ibc_ids = wind_batch(len(SCENARIOS))
    ibc_all = jw.simulate(jw.IBC(), ibc_wind, faults=jw.stack_faults([jw.paper_faults(s) for s in SCENARIOS for _ in WINDS]),
                          config=cfg, key=KEY, turbine_ids=ibc_ids)
    RUNS.append(run_rows(ibc_all.metrics, [{}], "ibc", "-"))
    runs = pd.concat(RUNS, ignore_index=True)
    runs["lD0"] = runs.kd0 / nussbaum(runs.xi0.to_numpy())
    write_runs(runs, args.out / "runs.parquet")
    wall = time.time() - t0
    import json

    (args.out / "run.json").write_text(json.dumps({"duration": args.duration, "wall_s": wall,
                                                   "ibc_C1": [float(x) for x in ibc["C1"]]}, indent=2))
    (args.out / "results.md").write_text(report(df, ibc["C1"], args, wall))
    print(f"wrote {args.out}/results.md and designs.csv in {wall:.0f} s")


COLS = ["variant", "xi0_pi", "lam", "kd0", "lD0", "score", "score_full_load", "n_flagged", "sign_reversals", "stalls",
        "over_speeds", "min_margin_h", "min_damping", "C1", "C2", "C3", "gen_speed_rms_error", "time_at_rate_limit_s"]


def _best(df, feasible_col, score_col):
    d = df[df[feasible_col]]
    return None if d.empty else d.sort_values(score_col).iloc[0]


def _design(row):
    return (f"xi0 = {row.xi0_pi:.3g} pi, lam = {row.lam:g} 1/s, kd0 = {row.kd0:g} deg/(rad/s^2) "
            f"(lD0 = {row.lD0:.6g})")


def report(df, ibc_c1, args, wall):
    per_variant = df.groupby("variant", sort=False).agg(
        designs=("score", "size"), feasible=("feasible", "sum"), feasible_full_load=("feasible_full_load", "sum"),
        linear_ok=("linear_ok", "sum"), runs_flagged=("n_flagged", "sum"), sign_reversals=("sign_reversals", "sum"),
        stalls=("stalls", "sum"), over_speeds=("over_speeds", "sum")).reset_index()
    runs = len(WINDS) * len(SCENARIOS)
    per_variant["share of runs flagged"] = per_variant.runs_flagged / (per_variant.designs * runs)
    paper = df[df.variant == "paper"]
    paper_best = _best(paper, "feasible_full_load", "score_full_load")
    overall = _best(df, "feasible", "score")
    lines = [
        "# AdaptivePID design defaults on the credible baseline: how they were chosen", "",
        f"Command: `python studies/design_defaults.py --out {args.out}` ({wall:.0f} s wall on the 2-core machine).", "",
        "Credible baseline turbine (default torque controller); the baseline IBC as the reference. Six turbulent "
        "rotor-effective winds: " + ", ".join(f"{w:g} m/s class {c}" for w, c in WINDS) + f"; the paper's four "
        f"scenarios; {args.duration:g} s per run, noise on, float32; the same winds and noise for every design. "
        f"`score` = mean over the winds of (C1/C1_IBC + C2/C2_IBC + C3/C3_IBC)/3 in the normal scenario (1 = the "
        f"IBC); `score_full_load` the same over 18, 21, 25 m/s. Feasible: no flagged run, a drift margin of at "
        f"least {MARGIN_S / 3600:g} h in every run (`min_margin_h`), every closed-loop mode damped at "
        f"{', '.join(f'{w:g}' for w in LINEAR_WINDS)} m/s (`min_damping` > 0); `feasible_full_load`: the same on the "
        "winds of 18 m/s and above only. IBC C1 on the six winds: " + ", ".join(f"{x:.3g}" for x in ibc_c1) + ".",
        "", "## Per variant", "", markdown_table(per_variant, ".3g"), ""]
    for variant, g in df.groupby("variant", sort=False):
        show = g.sort_values(["feasible", "score"], ascending=[False, True]).head(8)
        lines += [f"## {variant}: the eight best designs (feasible first)", "", markdown_table(show[COLS], ".4g"), ""]
    lines += ["## The defaults", ""]
    linear = df[df.linear_ok]
    lines += [f"The linear screen leaves {len(linear) // len(ADAPTIVE_VARIANTS)} of {len(df) // len(ADAPTIVE_VARIANTS)} "
              "design values (the same for every variant, whose laws differ only away from the trim): "
              + ("; ".join(f"{_design(r)}" for r in linear.drop_duplicates(['xi0', 'lam', 'kd0']).itertuples())
                 or "none") + ". Least damping ratio by (lam, kd0), the best over xi0 and the variants (-1: a "
              "growing real mode; at kd0 = 25 the estimate a_hat runs away, the steady Z = beta/KD being large; "
              "kd0 = 200 leaves the tower mode negatively damped at 13 m/s, kd0 = 50 at 25 m/s):", "",
              markdown_table(df.groupby(["lam", "kd0"]).min_damping.max().unstack().reset_index(), ".3g"), ""]
    n_paper_feasible = int(paper.feasible.sum())
    lines += [f"{n_paper_feasible} of {len(paper)} paper-form designs were feasible over the whole range, "
              f"{int(paper.feasible_full_load.sum())} in full load."]
    if paper_best is not None:
        chosen, why = paper_best, "the best full-load-feasible paper-form design"
    elif overall is not None:
        chosen, why = overall, (f"no paper-form design is feasible even in full load, so these are the design "
                                f"values of the best feasible design of all, that of the `{overall.variant}` variant: "
                                "the paper's law and its variants then differ only by the law")
    else:
        chosen, why = None, "no design at all was feasible"
    if chosen is not None:
        p = paper[(paper.xi0 == chosen.xi0) & (paper.lam == chosen.lam) & (paper.kd0 == chosen.kd0)].iloc[0]
        lines += ["", f"**Defaults of `jaxwind.AdaptivePID` (the paper's law): {_design(chosen)}, sigma0 = 1, "
                  f"sigma1 = 1e-5, filter_tau_s = 0.05 s, speed from the generator sensor** ({why}). With them the "
                  f"paper's law was flagged in {int(p.n_flagged)} of {runs} runs ({int(p.sign_reversals)} sign "
                  f"reversals, {int(p.stalls)} stalls; {int(p.flagged_full_load)} in the full-load winds), its "
                  f"smallest drift margin {p.min_margin_h:.3g} h ({p.min_margin_full_load_h:.3g} h in full load)."]
    if overall is not None:
        lines += ["", f"The best feasible design of all: the `{overall.variant}` variant (dead-zone "
                  f"|Z| <= {DEADZONE_PITCH_DEG / overall.kd0:.3g}), {_design(overall)}, score {overall.score:.3f} "
                  f"(full load {overall.score_full_load:.3f}; the IBC scores 1), smallest drift margin "
                  f"{overall.min_margin_h:.3g} h, least closed-loop damping {overall.min_damping:.4f}, no flagged "
                  "run. `AdaptivePID.variant(name)` applies these design values."]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
