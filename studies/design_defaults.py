"""How the AdaptivePID defaults were chosen (docs/MODEL.md 4.2: the design values are missing).

    python studies/design_defaults.py --out studies/results/design_defaults

A batched sweep on the normal scenario (no faults), sensor noise ON, full-load turbulent wind
(``jaxwind.mfo.study_wind``: IEC class B Kaimal, rotor-averaged, mean 18 m/s) on the two wind
realisations that the MFO-PID tuning also uses (``full_load_wind_ids(2, skip=1)``; the paper
reproduction evaluates on another one), 1300 s each (the length of the paper's fault scenarios).

Score [choice, the same as the MFO-PID objective]: ``(C1/C1_IBC + C2/C2_IBC + C3/C3_IBC)/3`` per
wind on the normal scenario, IBC on the same wind, averaged over the winds. Lower is better; 1 is
the IBC. Every design also runs the paper's three fault scenarios (docs/MODEL.md section 2) on the same
winds, for feasibility only: a design is feasible when (i) no run of any scenario is flagged, (ii)
``xi`` stays inside its initial positive lobe of ``N`` in every run (``xi`` only grows; once it
leaves the lobe the sign of the gain flips; the faulty scenarios were added to (i)-(ii) after a
normal-only selection let xi run away under the hydraulic leak), and (iii) the
closed loop linearised at the trim (frozen adaptation, noise off) is no less stable than the
IBC's at 14, 16, 18, 20, 22 and 25 m/s: the largest eigenvalue modulus of the one-step map
(0.01 s) must not exceed the IBC's largest over those winds. (iii) was added after the first
run of this study picked a design that scored best while living in a rate-limited limit cycle
(eigenvalue modulus up to 1.03 per step, i.e. an e-folding time of 0.3 s).

- Stage A (options): at a reference design, the measurement source (``gen_speed`` = wg/Ng or the
  rotor-speed sensor) and the low-pass time constants on e and on de.
- Stage B (design values): with stage A's speed source, a full grid over ``xi0`` x ``lam`` x
  ``kd0 = lD0*N(xi0)`` (the initial derivative gain, deg/(rad/s^2); sweeping it instead of lD0
  keeps the loop gain comparable across xi0) x ``sigma0`` x ``sigma1`` x the filters on e and
  on de; ``a_hat0 = 0``. Every design gets the linear screen (iii) first; only those that pass
  are simulated (one batch). ``xi0 = 10 pi`` and ``lam < 0.5`` are left out: no design with them
  was feasible in a first run of this study (the xi drift ~ beta^2/(KD*N(xi0)) is 4-9 times
  faster at 10 pi); that first run (lam 0.25-0.7 only) also showed that the result hinges on lam.
- Stage C: the options of stage A again, at stage B's design; the best of stage C (by the same
  score and feasibility) is the final default (one more step of the coordinate search).

The plant is the paper's, as published (``TorqueController.as_published()``, ``IBC.paper()`` as
the reference), on which the stored results were measured; the redo on the credible baseline is a
separate issue.

It writes ``stage_a.csv``, ``stage_b.csv``, ``stage_c.csv`` and ``results.md`` (the chosen values
and how) into ``--out`` and prints the table. About 5 minutes on 2 cores (more when the machine is shared).
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np
import pandas as pd

import jaxwind as jw
from jaxwind.controllers import AdaptivePID, nussbaum, nussbaum_lobe_end
from jaxwind.mfo import criteria_score, full_load_wind_ids, study_wind

from _common import markdown_table

DURATION_S = 1300.0
TORQUE = jw.TorqueController.as_published()  # the paper's plant, as the stored results
SCENARIOS = ("none", "dynamic-change", "bias-pw", "effectiveness-hl")  # docs/MODEL.md section 2
REFERENCE = dict(xi0=20 * np.pi, lam=0.5, kd0=400.0, sigma0=0.1, sigma1=1e-4)
OPTIONS = dict(speed_source=("gen_speed", "rotor_speed"), filter_tau_s=(0.0, 0.05, 0.1),
               accel_filter_tau_s=(0.0, 0.01, 0.05))
GRID = dict(xi0=(20 * np.pi, 30 * np.pi), lam=(0.5, 1.0, 1.5, 2.0), kd0=(100.0, 200.0, 400.0, 800.0),
            sigma0=(0.1, 1.0), sigma1=(1e-5, 1e-4, 1e-3), filter_tau_s=(0.0, 0.05), accel_filter_tau_s=(0.0, 0.05))
LINEAR_WINDS = (14.0, 16.0, 18.0, 20.0, 22.0, 25.0)


def linear_radius(ctrl, winds=LINEAR_WINDS, dt=0.01):
    """Largest eigenvalue modulus of the closed loop's one-step map (plant RK4 + controller +
    torque law, noise off; the adaptive states are part of the state) at the trim of each wind;
    ``ctrl`` may hold per-design leaves of shape (n,). Float64. Shape (n, len(winds))."""
    import jax
    import jax.flatten_util
    import jax.numpy as jnp

    from jaxwind.torque import full_load_torque
    from jaxwind.plant import PlantInputs, PlantState, loads, measure, pitch_accel, rk4_step, rotor_accel

    p = jw.default_params()
    with jax.enable_x64(True):
        n = max([np.size(x) for x in jax.tree_util.tree_leaves(ctrl)] + [1])
        nw = len(winds)
        ctrl = jax.tree_util.tree_map(lambda x: np.tile(np.broadcast_to(np.asarray(x, float), (n,)), nw), ctrl)
        leaves, tdef = jax.tree_util.tree_flatten(ctrl)
        wn2 = p.pitch.wn_nominal**2
        wnxi = p.pitch.wn_nominal * p.pitch.xi_nominal
        v_all = np.repeat(np.asarray(winds, float), n)
        tr = jw.trim_rated(p, v_all)
        c0 = jax.tree_util.tree_map(lambda x: np.asarray(x), ctrl.init(tr, p))

        def jac(cleaves, st, cs, cmd, v):
            c = jax.tree_util.tree_unflatten(tdef, cleaves)
            flat, unravel = jax.flatten_util.ravel_pytree((st, cs, cmd))

            def f(z):
                st, cs, cmd = unravel(z)
                aero = loads(st, v, p)
                meas = measure(st, rotor_accel(st, aero.torque, p), pitch_accel(st, cmd, wn2, wnxi), p)
                cs2, ref, _ = c.step(cs, meas, p, dt)
                new = rk4_step(st, PlantInputs(v, ref, full_load_torque(meas.gen_speed, p), wn2, wnxi), p, dt)
                return jax.flatten_util.ravel_pytree((new, cs2, ref))[0]

            return jax.jacfwd(f)(flat)

        bl = [jnp.asarray(x, jnp.float64) for x in leaves]
        st = PlantState(*[jnp.asarray(x, jnp.float64) for x in tr.state])
        cs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float64), (n * nw,)), c0)
        jm = np.asarray(jax.jit(jax.vmap(jac))(bl, st, cs, jnp.asarray(tr.pitch_deg, jnp.float64),
                                               jnp.asarray(v_all)))
    radius = np.abs(np.linalg.eigvals(jm)).max(axis=1)
    return radius.reshape(nw, n).T


def _controller(rows, speed_source, repeat=1):
    col = lambda key: np.repeat(np.array([r[key] for r in rows], float), repeat)  # noqa: E731
    return AdaptivePID(lam=col("lam"), lD0=col("kd0") / nussbaum(col("xi0")), sigma0=col("sigma0"),
                       sigma1=col("sigma1"), xi0=col("xi0"), filter_tau_s=col("filter_tau_s"),
                       accel_filter_tau_s=col("accel_filter_tau_s"), speed_source=speed_source)


def _tile_faults(spec, reps):
    """Repeat a stacked FaultSpec ``reps`` times along the turbine axis."""
    return jw.FaultSpec(*[np.tile(np.asarray(f), (reps,) + (1,) * (np.ndim(f) - 1)) for f in spec])


def evaluate(rows, ids, ibc, config, r_ibc, speed_source="gen_speed", screen=False):
    """Score the designs ``rows`` (list of dicts): the linear radius of each, then ONE batched
    simulation of every design on every wind id and every paper scenario (with ``screen``, only of
    the designs that pass the linear screen; the others get ``sim_score`` NaN, not simulated).
    ``sim_score`` is the normal scenario's; the faulty scenarios count for feasibility only."""
    radius = linear_radius(_controller(rows, speed_source)).max(axis=1)
    lin_ok = radius <= r_ibc
    run = [i for i in range(len(rows)) if lin_ok[i] or not screen]
    m, k = len(ids), len(SCENARIOS)
    sub = [rows[i] for i in run]
    faults = _tile_faults(jw.stack_faults([jw.paper_faults(s) for s in SCENARIOS]), len(sub) * m)
    res = jw.simulate(_controller(sub, speed_source, m * k), study_wind(), torque=TORQUE, faults=faults, config=config,
                      turbine_ids=np.tile(np.repeat(ids, k), len(sub)))
    mt = res.metrics
    # turbine order: design-major, then wind, then scenario (scenario 0 = normal)
    ref = {key: np.tile(np.repeat(ibc[key], k), len(sub)) for key in ("C1", "C2", "C3")}
    score = criteria_score(mt, ref).reshape(len(sub), m, k)
    xi0 = np.repeat(np.array([r["xi0"] for r in sub], float), m * k)
    in_lobe = (mt["xi_final"] < nussbaum_lobe_end(xi0)).reshape(len(sub), m, k)
    flagged = mt["flagged"].reshape(len(sub), m, k)
    normal = lambda key: mt[key].reshape(len(sub), m, k)[:, :, 0]  # noqa: E731
    out = [{**r, "speed_source": speed_source, "score": np.inf, "sim_score": np.nan, "feasible": False,
            "linear_radius": float(radius[i]), "linear_ok": bool(lin_ok[i])} for i, r in enumerate(rows)]
    for j, i in enumerate(run):
        ok_normal = bool(np.all(np.isfinite(score[j, :, 0])) and np.all(in_lobe[j, :, 0]))
        ok_faults = bool(not np.any(flagged[j]) and np.all(in_lobe[j]))
        feas = ok_normal and ok_faults and bool(lin_ok[i])
        out[i].update({"score": float(np.mean(score[j, :, 0])) if feas else np.inf,
                       "sim_score": float(np.mean(score[j, :, 0])) if ok_normal else np.inf,
                       "faults_ok": ok_faults, "feasible": feas,
                       "n_flagged": int(np.sum(flagged[j])), "n_left_lobe": int(np.sum(~in_lobe[j])),
                       **{key: float(np.mean(normal(key)[j])) for key in ("C1", "C2", "C3", "gen_speed_rms_error",
                                                                          "time_at_rate_limit_s", "pitch_travel_deg")},
                       "xi_drift": float(np.max(mt["xi_final"].reshape(len(sub), m, k)[j] - xi0[j * m * k])),
                       "kd_final": float(np.mean(normal("kd_eff_final")[j])),
                       "a_hat_max": float(np.max(mt["a_hat_max_abs"].reshape(len(sub), m, k)[j]))})
    return out


def run_options(design, ids, ibc, config, r_ibc):
    rows = []
    design = {k: v for k, v in design.items() if k not in ("filter_tau_s", "accel_filter_tau_s", "speed_source")}
    for src in OPTIONS["speed_source"]:
        sub = [{**design, "filter_tau_s": a, "accel_filter_tau_s": b}
               for a, b in itertools.product(OPTIONS["filter_tau_s"], OPTIONS["accel_filter_tau_s"])]
        rows += evaluate(sub, ids, ibc, config, r_ibc, speed_source=src)
    return pd.DataFrame(rows)


def best(df, key="score"):
    feas = df[np.isfinite(df[key])]
    if feas.empty:
        raise RuntimeError("no feasible design")
    return feas.sort_values(key).iloc[0]


def fmt(df, cols, n=None):
    d = df[cols].copy()
    if "linear_radius" in d:
        d["linear_radius"] = d["linear_radius"].map(lambda x: f"{x:.6f}")
    if n is not None:
        d = d.head(n)
    return markdown_table(d)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("studies/results/design_defaults"))
    ap.add_argument("--duration", type=float, default=DURATION_S, help="horizon per run, s")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    config = jw.SimConfig(duration_s=args.duration, noise=True)
    ids = full_load_wind_ids(2, skip=1, duration_s=args.duration)
    ibc = jw.simulate(jw.IBC.paper(), study_wind(), torque=TORQUE, config=config, turbine_ids=ids,
                      n_turbines=len(ids)).metrics
    r_ibc_w = linear_radius(jw.IBC.paper(kp=np.array([4.0])))[0]
    r_ibc = float(r_ibc_w.max())
    print(f"wind ids {ids.tolist()}; IBC C1 {ibc['C1']}, C2 {ibc['C2']}, C3 {ibc['C3']}; "
          f"IBC linear radius {np.round(r_ibc_w, 6).tolist()}")

    stage_a = run_options(REFERENCE, ids, ibc, config, r_ibc).sort_values(["score", "sim_score"])
    stage_a.to_csv(args.out / "stage_a.csv", index=False)
    opt = best(stage_a, "sim_score")
    options = {"speed_source": opt.speed_source}
    print(f"stage A ({time.time() - t0:.0f} s): best options {options}, score {opt.sim_score:.4f}")

    rows = [dict(zip(GRID, v)) for v in itertools.product(*GRID.values())]
    stage_b = pd.DataFrame(evaluate(rows, ids, ibc, config, r_ibc, speed_source=options["speed_source"], screen=True))
    n_sim = int(stage_b.linear_ok.sum())
    stage_b["lD0"] = stage_b.kd0 / nussbaum(stage_b.xi0.to_numpy())
    stage_b = stage_b.sort_values(["score", "sim_score"])
    stage_b.to_csv(args.out / "stage_b.csv", index=False)
    chosen = best(stage_b)
    design = {k: float(chosen[k]) for k in ("xi0", "lam", "kd0", "sigma0", "sigma1", "filter_tau_s",
                                            "accel_filter_tau_s")}
    print(f"stage B ({time.time() - t0:.0f} s): {int(stage_b.feasible.sum())} of {len(stage_b)} feasible; "
          f"best {design}, score {chosen.score:.4f}")

    stage_c = run_options(design, ids, ibc, config, r_ibc).sort_values(["score", "sim_score"])
    stage_c.to_csv(args.out / "stage_c.csv", index=False)
    wall = time.time() - t0
    final_opt = best(stage_c)
    final = {**design, "speed_source": final_opt.speed_source, "filter_tau_s": float(final_opt.filter_tau_s),
             "accel_filter_tau_s": float(final_opt.accel_filter_tau_s)}
    print(f"stage C ({wall:.0f} s): best options {final_opt.speed_source}, tau {final_opt.filter_tau_s}, "
          f"accel tau {final_opt.accel_filter_tau_s}, score {final_opt.score:.4f}")
    print(f"FINAL DEFAULTS: {final}, lD0 = {final['kd0'] / float(nussbaum(final['xi0'])):.6g}")

    cols = ["score", "sim_score", "faults_ok", "linear_radius", "xi0", "lam", "kd0", "lD0", "sigma0", "sigma1",
            "filter_tau_s", "accel_filter_tau_s", "C1", "C2", "C3", "gen_speed_rms_error", "time_at_rate_limit_s", "xi_drift", "kd_final"]
    ocols = ["score", "sim_score", "faults_ok", "linear_radius", "speed_source", "filter_tau_s", "accel_filter_tau_s", "n_flagged",
             "n_left_lobe", "C1", "C2", "C3", "gen_speed_rms_error", "time_at_rate_limit_s", "xi_drift"]
    marg = []
    for k in GRID:
        g = stage_b.groupby(k).agg(best_score=("score", "min"), feasible=("feasible", "sum"),
                                   best_sim_score=("sim_score", "min"), linear_ok=("linear_ok", "sum"),
                                   runs=("score", "size"))
        marg.append(f"**{k}**\n\n" + markdown_table(g.reset_index()))
    n_feas = int(stage_b.feasible.sum())
    text = f"""# AdaptivePID design defaults: how they were chosen

Command: `python studies/design_defaults.py --out {args.out}` ({wall:.0f} s wall on this machine).

Sensor noise on, full-load turbulent wind (IEC class B, rotor-averaged, mean
{jw.mfo.WIND_MEAN_SPEED} m/s; wind ids {ids.tolist()} of `jaxwind.mfo.full_load_wind_ids(2, skip=1)`), {args.duration:g} s per
run; every design on the normal scenario and the three fault scenarios of docs/MODEL.md section 2.
`sim_score` = mean over the winds of (C1/C1_IBC + C2/C2_IBC + C3/C3_IBC)/3 on the normal scenario
(1 = the IBC, lower is better; inf when a normal run was flagged or xi left its initial lobe of N);
`faults_ok`: no fault-scenario run flagged and xi in its lobe in all of them; `linear_radius` =
the largest eigenvalue modulus per 0.01 s step of the closed loop linearised at the trim of 14-25
m/s (the IBC's: {np.round(r_ibc_w, 6).tolist()}, max {r_ibc:.6f}); `score` = `sim_score` where
`linear_radius` <= the IBC's max and `faults_ok`, else inf. The design with the lowest `score` is chosen.
IBC on these winds: C1 = {np.round(ibc['C1'], 5).tolist()}, C2 = {np.round(ibc['C2'], 5).tolist()} rad/s,
C3 = {np.round(ibc['C3'], 0).tolist()} W.

## Stage A: measurement source and filters at the reference design {REFERENCE}

{fmt(stage_a, ocols)}

Kept for stage B (best `sim_score`): speed source `{options['speed_source']}`; both filters are
stage-B dimensions.

## Stage B: design values ({len(stage_b)} designs; {n_sim} passed the linear screen and were simulated on {len(ids)} winds in one batch; {n_feas} feasible)

Ten best:

{fmt(stage_b, cols, 10)}

Per value of each design parameter: the best `score`, how many designs were feasible, the best
`sim_score` and how many passed the linear screen:

{(chr(10) + chr(10)).join(marg)}

Stage B's best: xi0 = {design['xi0'] / np.pi:.3g} pi, lam = {design['lam']:g}, kd0 = {design['kd0']:g},
sigma0 = {design['sigma0']:g}, sigma1 = {design['sigma1']:g}, accel_filter_tau_s = {design['accel_filter_tau_s']:g} s
(score {chosen.score:.4f}).

## Stage C: the options again at stage B's design

{fmt(stage_c, ocols)}

## Final defaults (`jaxwind.AdaptivePID`)

xi0 = {final['xi0']:.6g} ({final['xi0'] / np.pi:.3g} pi), lam = {final['lam']:g} 1/s,
kd0 = {final['kd0']:g} deg/(rad/s^2), i.e. lD0 = kd0/N(xi0) = {final['kd0'] / float(nussbaum(final['xi0'])):.6g},
sigma0 = {final['sigma0']:g} 1/s, sigma1 = {final['sigma1']:g}, a_hat0 = 0, speed source
`{final['speed_source']}`, filter_tau_s = {final['filter_tau_s']:g} s (on e), accel_filter_tau_s =
{final['accel_filter_tau_s']:g} s (on de); score {final_opt.score:.4f} (1 = the IBC), linear radius
{final_opt.linear_radius:.6f} (IBC {r_ibc:.6f}), pitch rate at its 8 deg/s limit {final_opt.time_at_rate_limit_s:.0f} s of
{args.duration:g} s (mean of the two winds).

Caveats. Two wind realisations only; the closed loop is close to the stability boundary (the IBC's
too: eigenvalue modulus above 1 at 14, 16 and 18 m/s) and in turbulence both switch between a
quiet regime and a rate-limited torsional limit cycle, so neighbouring designs differ by chance as
much as by design: {n_feas} of {len(stage_b)} stage-B designs were feasible; most of the rest let xi
run away (the adaptive gain rises during a rate-limited oscillation, which feeds it).
"""
    (args.out / "results.md").write_text(text)
    print(fmt(stage_b, cols, 10))
    print(f"wrote {args.out}/results.md in {wall:.0f} s")


if __name__ == "__main__":
    main()
