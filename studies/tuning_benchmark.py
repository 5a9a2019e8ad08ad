"""The tuning benchmark: gradients over long horizons, and the gradient against five baselines.

    python studies/tuning_benchmark.py --out studies/results/tuning_benchmark          # every part
    python studies/tuning_benchmark.py --out ... --parts gradcheck segments poorstart sweep costs defaults

Scenario: ``studies/tuning_benchmark.toml`` (winds U(4, 25) m/s, IEC A-C, the paper's fault set
randomised), float32 unless stated. Parts (each writes its own files under ``--out``; a part not
rerun keeps its stored files):

- ``gradcheck``: the gradient of the tuning objective (``jaxwind.tuning``) at 600 s under the faults
  for the IBC (kp, ki) and the MFO-PID (kp, ki, kd), at the defaults and at a point half a log unit
  above them: full backpropagation and segments of 5, 20, 60 and 200 s (truncated backpropagation),
  in float32 and float64, against central finite differences of the float64 objective
  (``gradcheck.csv``). Every segment length and point runs in one batch.
- ``segments``: tuning at 600 s under the faults from the defaults, the full gradient against segments
  and with ``tune.turbine_clip = 3`` (one training batch, each variant its own run, in lockstep), each result evaluated on held-out
  turbines with paired bootstrap intervals (``segments.csv``, ``segments_runs.parquet``).
- ``poorstart``: the held-out check of issue 22: the IBC from kp 0.8, ki 0.15, full-load turbulence,
  no faults, 150 s, training batches of 16, 32 and 64 turbines (3 batches each) and 48 common
  held-out turbines, 10 gradient evaluations (the trust-region rule with the plain and the clipped
  mean of the turbines' gradients; at 16 also Adam at learning rate 0.15 and the smoothed gradient)
  against random search of the same budget in forward-equivalents (``poorstart.csv``,
  ``poorstart_turbines.parquet``: held-out risk per turbine and design, ``poorstart_runs.parquet``).
- ``sweep``: every method (gradient, the gradient with ``tune.turbine_clip = 3``, random search,
  CMA-ES with a local and a global initial step, MFO, TPE) on the three controllers, ``REPS`` repetitions each with its own training batch and optimizer
  seed, the incumbent of each run recorded at 17, 60 and 200 forward-equivalents (a gradient
  evaluation costs ``1 + c_b``, ``c_b`` the backward pass's measured cost in forward runs), every
  incumbent evaluated on one common held-out set (``runs.parquet``, ``sweep_differences.csv``). Each
  gradient variant is charged its own ``c_b`` (the clipped one too), from five timed calls.
- ``costs``: ``c_b`` of every gradient variant (plain, clipped, smoothed, float64, segments of 20 s) on
  the IBC at 600 s under the faults, each the ratio of the medians of five interleaved timed calls
  after compilation, the machine's load beside (``costs.csv``).
- ``defaults``: ``jaxwind.tuning.tune`` with its defaults (multi-start, gradient check, SNR-sized
  batch) on the IBC from the poor start at 600 s under the faults, against random search of the same
  budget, held-out turbines of its own (``defaults/``).
- ``highdim``: issue 34's comparison on the 21 values of the gain-scheduled IBC
  (``jaxwind.scheduled_ibc``) at 600 s under the faults, winds across the operating range: ``HD_REPS``
  repetitions of the gradient (``HD_EVALS`` trust-region evaluations) against random search, CMA-ES
  and TPE at 1x, 3x and 10x the gradient's budget, each repetition its own training batch, one common
  held-out set, paired t intervals over the repetitions (``highdim/``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from _common import markdown_table

HERE = Path(__file__).resolve().parent
STUDY_FILE = HERE / "tuning_benchmark.toml"
CONTROLLERS = {"ibc": {"kind": "ibc"}, "mfo-pid": {"kind": "mfo-pid"},
               "adaptive-pid": {"kind": "adaptive-pid", "variant": "antiwindup+xi-deadzone"}}
PARAMETERS = {"ibc": ("kp", "ki"), "mfo-pid": ("kp", "ki", "kd"), "adaptive-pid": ("lam", "sigma0", "sigma1", "lD0")}
# gradcheck
GC_SEGMENTS = (None, 5.0, 20.0, 60.0, 200.0)  # s; None: full backpropagation
GC_TURBINES = 8
GC_HORIZON_S = 600.0
GC_SHIFT = 0.5  # the second point: every log value + 0.5
GC_FD_STEPS = (0.01, 0.1)  # log units


def load(kind: str, inputs=None, **study_changes):
    """The benchmark's study for controller ``kind`` (a key of ``CONTROLLERS``); ``inputs`` replaces
    its ``[inputs]`` table, ``study_changes`` its fields."""
    from jaxwind import study as st

    doc = dict(st.read_toml(STUDY_FILE))
    doc["controllers"] = [{**CONTROLLERS[kind], "label": kind}]
    if inputs is not None:
        doc["inputs"] = dict(inputs)
    study = st.parse_study(doc, str(STUDY_FILE), base_dir=HERE)
    return dataclasses.replace(study, **study_changes) if study_changes else study


def _json(path: Path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1, default=float))


# --------------------------------------------------------------------------------------------
# gradcheck
# --------------------------------------------------------------------------------------------
def gradcheck_one(kind: str, dtype: str) -> dict:
    """Gradients of every segment length at both points, and (float64 only) the central differences."""
    import jax
    import jax.numpy as jnp

    from jaxwind import study as st
    from jaxwind.tuning import Batch, TuneSpec, reference_criteria, turbine_risk

    study = load(kind, samples=GC_TURBINES, duration_s=GC_HORIZON_S, dtype=dtype)
    rows = st.sample_inputs(study)
    names = PARAMETERS[kind]
    spec_ctrl = study.controllers[0]
    base = spec_ctrl.build()
    x_start = np.log([float(getattr(base, n)) for n in names])
    points = [x_start, x_start + GC_SHIFT]
    spec = TuneSpec()
    n, d = GC_TURBINES, len(names)
    segs = [GC_HORIZON_S * 2 if s is None else s for s in GC_SEGMENTS]
    k = len(points) * len(segs)
    t0 = time.perf_counter()
    ref_b = Batch(study, rows, spec_ctrl, GC_HORIZON_S)
    ref = {key: jnp.asarray(v) for key, v in
           reference_criteria(ref_b.forward({nm: float(np.exp(x_start[i])) for i, nm in enumerate(names)})).items()}
    b = Batch(study, rows, spec_ctrl, GC_HORIZON_S, copies=k)
    ref_k = {key: jnp.tile(v, k) for key, v in ref.items()}
    seg_per_copy = np.array([s for _ in points for s in segs], float)

    def total(X, dyn, ref_k):  # X (k, d): the sum over copies of each copy's mean risk (copies independent)
        tr = b.traced({nm: jnp.exp(X[:, i]) for i, nm in enumerate(names)}, segment_s=seg_per_copy, dyn=dyn)
        r = turbine_risk(tr, ref_k, spec, b.controller, GC_HORIZON_S).reshape(k, n).mean(axis=1)
        return jnp.sum(r), r

    X = jnp.asarray(np.array([p for p in points for _ in segs]), dtype)
    (_, vals), grads = jax.jit(jax.value_and_grad(total, has_aux=True))(X, b.dyn, ref_k)
    grads, vals = np.asarray(grads, np.float64), np.asarray(vals, np.float64)
    wall_grad = time.perf_counter() - t0
    out = {"kind": kind, "dtype": dtype, "names": list(names), "points": [list(p) for p in points],
           "segments": [None if s is None else float(s) for s in GC_SEGMENTS], "grad": grads.tolist(),
           "value": vals.tolist(), "wall_grad_s": wall_grad, "turbines": n, "horizon_s": GC_HORIZON_S,
           "fault_kinds": rows.fault_kind.tolist(), "wind_speeds": rows.wind_speed.tolist()}
    if dtype == "float64":
        t0 = time.perf_counter()
        cands = []
        for p in points:
            for h in GC_FD_STEPS:
                for i in range(d):
                    e = np.zeros(d)
                    e[i] = h
                    cands += [p + e, p - e]
        kk = len(cands)
        bf = Batch(study, rows, spec_ctrl, GC_HORIZON_S, copies=kk)
        ref_f = {key: jnp.tile(v, kk) for key, v in ref.items()}
        Xf = jnp.asarray(np.array(cands))
        tr = bf.forward({nm: jnp.exp(Xf[:, i]) for i, nm in enumerate(names)})
        r = np.asarray(turbine_risk(tr, ref_f, spec, bf.controller, GC_HORIZON_S)).reshape(kk, n).mean(axis=1)
        fd = r.reshape(len(points), len(GC_FD_STEPS), d, 2)
        fd = (fd[..., 0] - fd[..., 1]) / (2 * np.asarray(GC_FD_STEPS))[None, :, None]
        out["fd"] = fd.tolist()
        out["fd_steps"] = list(GC_FD_STEPS)
        out["wall_fd_s"] = time.perf_counter() - t0
    return out


def gradcheck_table(results_dir: Path) -> pd.DataFrame:
    """One row per controller, point and segment length: the float32 and float64 gradients' norms and
    their cosines with each other and with the float64 central differences."""
    rows = []
    for kind in ("ibc", "mfo-pid"):
        f32 = results_dir / f"gradcheck_{kind}_float32.json"
        f64 = results_dir / f"gradcheck_{kind}_float64.json"
        if not f32.exists():
            continue
        a = json.loads(f32.read_text())
        b = json.loads(f64.read_text()) if f64.exists() else None  # the float64 half may be missing
        g32 = np.array(a["grad"])
        g64 = np.array(b["grad"]) if b else np.full_like(g32, np.nan)
        fd = np.array(b["fd"]) if b else None
        ns = len(a["segments"])
        for pi in range(len(a["points"])):
            for si, seg in enumerate(a["segments"]):
                j = pi * ns + si
                row = {"controller": kind, "point": "defaults" if pi == 0 else f"defaults + {GC_SHIFT:g} (log)",
                       "segment_s": "full" if seg is None else f"{seg:g}",
                       "norm_float32": np.linalg.norm(g32[j]), "norm_float64": np.linalg.norm(g64[j]),
                       "cos_float32_float64": _cos(g32[j], g64[j]),
                       "rel_err_float32": np.linalg.norm(g32[j] - g64[j]) / max(np.linalg.norm(g64[j]), 1e-300)}
                for hi, h in enumerate(GC_FD_STEPS):
                    row[f"cos_fd{h:g}"] = _cos(g32[j], fd[pi, hi]) if b else np.nan
                for hi, h in enumerate(GC_FD_STEPS):
                    row[f"cos64_fd{h:g}"] = _cos(g64[j], fd[pi, hi]) if b else np.nan
                # the two steps' differences against each other: is the objective smooth at that scale?
                row["cos_fd_steps"] = _cos(fd[pi, 0], fd[pi, -1]) if b else np.nan
                rows.append(row)
    return pd.DataFrame(rows)


def _gradcheck_reading(g: pd.DataFrame) -> list:
    """Plain-words reading of ``gradcheck.csv``: which gradients point where the objective falls, on the
    scale of a 0.01 and of a 0.1 log-unit step."""
    if "cos64_fd0.01" not in g.columns:
        return []
    out = []
    for (kind, point), d in g.groupby(["controller", "point"], sort=False):
        full = d[d.segment_s == "full"].iloc[0]
        seg = d[d.segment_s != "full"]
        per = lambda col: ", ".join(f"{r.segment_s} s {r[col]:.2f}" for _, r in seg.iterrows())  # noqa: E731
        out.append(
            f"- {kind} at {point}: the two central differences' cosine is {full.cos_fd_steps:.2f} "
            f"({'smooth' if full.cos_fd_steps > 0.9 else 'not smooth'} between the scales of 0.01 and 0.1). Full "
            f"gradient against the 0.01 and 0.1 differences: float64 {full['cos64_fd0.01']:.2f} and "
            f"{full['cos64_fd0.1']:.2f}, float32 {full['cos_fd0.01']:.2f} and {full['cos_fd0.1']:.2f} (float32 "
            f"against float64 {full.cos_float32_float64:.2f}). Segment gradients against the 0.1 differences: "
            f"float64 {per('cos64_fd0.1')}; float32 {per('cos_fd0.1')}.")
    return out + [""]


def _cos(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 and np.isfinite(na * nb) else np.nan


def run_gradcheck(out: Path, dtype: str, kinds=("ibc", "mfo-pid")):
    for kind in kinds:
        res = gradcheck_one(kind, dtype)
        _json(out / f"gradcheck_{kind}_{dtype}.json", res)
        print(f"gradcheck {kind} {dtype}: {res['wall_grad_s']:.0f} s", flush=True)


# --------------------------------------------------------------------------------------------
# shared
# --------------------------------------------------------------------------------------------
SEED = 23


def rows_of(study, samples: int, seed: int, held_out: bool = False):
    """``samples`` rows of ``study``'s inputs drawn with ``seed``; held-out rows get other winds and noise."""
    from jaxwind import study as st

    rows = st.sample_inputs(dataclasses.replace(study, samples=samples, seed=int(seed)))
    if held_out:
        rows["wind_seed"] = rows["wind_seed"] + 10_000_000
    return rows


def box_of(study, names):
    from jaxwind.tuning import _get, tunable_parameters

    base = study.controllers[0].build()
    torque0 = study.torque_controller()
    box = tunable_parameters(base, torque0)
    lower = np.log([box[n][0] for n in names])
    upper = np.log([box[n][1] for n in names])
    x0 = np.log([float(_get(base, torque0, n)) for n in names])
    return x0, lower, upper


def paired(d, rng, n_boot=2000):
    from jaxwind.analysis import bootstrap_mean

    mean, lo, hi = bootstrap_mean(np.asarray(d, float), n_boot, rng)
    return float(mean), float(lo), float(hi)


def timed_backward_cost(reps, X, calls: int = 5):
    """``c_b`` of one variant (``jaxwind.tuning.backward_cost``): the median of ``calls`` (>= 5) timed
    value-and-gradient calls over the median of as many forward calls on the same batch, interleaved,
    after compilation; ``(c_b, t_forward, t_gradient)`` (the medians, s)."""
    from jaxwind.tuning import backward_cost

    out = backward_cost(lambda: reps.forward(X), lambda: reps.value_and_grad(X), calls=calls)
    timed_backward_cost.last = out  # every call's times, and the CPU-time figures
    return out["c_b"], out["forward_s"], out["gradient_s"]


def records_frame(records, names, **extra):
    out = []
    for q in records:
        row = {k: v for k, v in q.items() if k != "x"}
        row.update({n: float(np.exp(q["x"][i])) for i, n in enumerate(names)})
        row.update(extra)
        out.append(row)
    return pd.DataFrame(out)


# --------------------------------------------------------------------------------------------
# segments: tuning at 600 s under the faults, full gradient against segments
# --------------------------------------------------------------------------------------------
SEG_VARIANTS = (None, 5.0, 20.0, 60.0, (None, 3.0), (60.0, 3.0))  # segment length (None: full), or (length, turbine clip)
SEG_TRAIN, SEG_HOLD, SEG_EVALS, SEG_HORIZON_S = 6, 24, 6, 600.0


def run_segments(out: Path, kinds=("ibc", "mfo-pid")):
    from jaxwind.tuning import Replicas, TuneSpec, evaluate_designs, incumbents, minimize_gradient_lockstep

    spec = TuneSpec()
    tables, runs = [], []
    cases = [(kind, "defaults") for kind in kinds] + ([("ibc", "poor start")] if "ibc" in kinds else [])
    for kind, start in cases:
        t0 = time.perf_counter()
        study = load(kind, duration_s=SEG_HORIZON_S)
        names = PARAMETERS[kind]
        x0, lo, hi = box_of(study, names)
        if start == "poor start":  # the poor-start check's gains, here at 600 s under the faults
            x0 = np.log([PS_START[n] for n in names])
        train = rows_of(study, SEG_TRAIN, SEED + 1)
        hold = rows_of(study, SEG_HOLD, SEED + 2, held_out=True)
        variants = [v if isinstance(v, tuple) else (v, 0.0) for v in SEG_VARIANTS]
        segs = [2 * SEG_HORIZON_S if v is None else v for v, _ in variants]
        reps = Replicas(study, [train] * len(segs), study.controllers[0], SEG_HORIZON_S, names, spec, x0,
                        segment_s=segs, turbine_clip=[c for _, c in variants])
        recs = minimize_gradient_lockstep(reps.value_and_grad, np.repeat(x0[None], len(segs), axis=0), lo, hi,
                                          SEG_EVALS, rule="trust-region", radius=0.5)
        labels = [("full" if v is None else f"{v:g} s") + (f", turbine clip {c:g}" if c else "") for v, c in variants]
        runs.append(records_frame(recs, names, controller=kind, start=start).assign(
            segment=lambda d: [labels[i] for i in d.replica]))
        inc = incumbents(recs, [SEG_EVALS])
        xs = np.array([x0] + [inc[(i, SEG_EVALS)][0] for i in range(len(segs))])
        risk, per = evaluate_designs(study, hold, study.controllers[0], SEG_HORIZON_S, spec, xs, names, chunk=len(segs))
        rng = np.random.default_rng(SEED)
        for i, lab in enumerate(["start"] + labels):
            row = {"controller": kind, "from": start, "design": lab, "held_out_risk": float(risk[i].mean()),
                   "flagged": int((per[i]["flag_code"] > 0).sum()),
                   "max_overspeed": float(np.nanmax(per[i]["max_overspeed"])),
                   "training_risk": float(inc[(i - 1, SEG_EVALS)][1]) if i else float(recs[0]["value"]),
                   **{n: float(np.exp(xs[i][j])) for j, n in enumerate(names)}}
            if i:
                row.update(zip(("diff_vs_start", "ci_low", "ci_high"), paired(risk[i] - risk[0], rng)))
                row.update(zip(("diff_vs_full", "ci_low_full", "ci_high_full"), paired(risk[i] - risk[1], rng)))
            tables.append(row)
        tables[-1 - len(segs)]["wall_s"] = time.perf_counter() - t0
        print(f"segments {kind} from {start}: {time.perf_counter() - t0:.0f} s", flush=True)
    tables, runs = pd.DataFrame(tables), pd.concat(runs, ignore_index=True)
    if (out / "segments.csv").exists():  # the controllers not rerun keep their stored rows
        old = pd.read_csv(out / "segments.csv")
        tables = pd.concat([old[~old.controller.isin(kinds)], tables], ignore_index=True)
        old = pd.read_parquet(out / "segments_runs.parquet")
        runs = pd.concat([old[~old.controller.isin(kinds)], runs], ignore_index=True)
    tables.to_csv(out / "segments.csv", index=False)
    runs.to_parquet(out / "segments_runs.parquet", compression="zstd")


# --------------------------------------------------------------------------------------------
# poorstart: the held-out check of issue 22
# --------------------------------------------------------------------------------------------
PS_START = {"kp": 0.8, "ki": 0.15}
PS_TRAIN_SIZES, PS_REPS, PS_HOLD, PS_EVALS, PS_HORIZON_S = (16, 32, 64), 3, 48, 10, 150.0
PS_CLIP = 3.0  # tune.turbine_clip of the clipped variant
PS_SMOOTHING = 0.2  # log units: the smoothed gradient's width (tune.smoothing), at the smallest size
PS_INPUTS = {"wind_speed": {"dist": "uniform", "low": 14, "high": 24}, "turbulence": "B", "fault_kind": "none"}


PG_POINTS = {"start": (0.8, 0.15), "kp 3, ki 0.1": (3.0, 0.1), "kp 5.8, ki 0.1": (5.84, 0.1), "kp 4.6, ki 0.5": (4.6, 0.5)}
PG_TRAIN, PG_FD_STEPS, PG_CLIPS = 64, (0.1, 0.3), (1.0, 3.0)


def run_poorgrad(out: Path):
    """The turbines' own gradients on the poor-start case (the first 64-turbine training batch of
    ``poorstart``) at ``PG_POINTS`` along the gradient's path, in float32 and float64: their norms'
    spread, and the cosine of the plain mean, the clipped means (``tune.turbine_clip``) and the
    coordinate-wise median with central differences of the batch's objective at ``PG_FD_STEPS``
    (``poorgrad.csv``)."""
    import jax
    import jax.numpy as jnp

    from jaxwind.tuning import (Batch, TuneSpec, clipped_mean, per_turbine_value_and_grad, reference_criteria,
                                turbine_risk)

    t0 = time.perf_counter()
    spec = TuneSpec()
    study = load("ibc", duration_s=PS_HORIZON_S, eval_start_s=30.0, inputs=PS_INPUTS)
    names = PARAMETERS["ibc"]
    rows = rows_of(study, PG_TRAIN, SEED + 11)
    n, d = len(rows), len(names)
    x0 = np.log([PS_START[k] for k in names])
    table = []
    for dtype in ("float32", "float64"):
        if dtype == "float64" and not jax.config.jax_enable_x64:
            print("poorgrad: float64 skipped (needs JAX_ENABLE_X64=1)", flush=True)
            continue
        b = Batch(study, rows, study.controllers[0], PS_HORIZON_S, dtype=dtype)
        steps = [(h, i, sgn) for h in PG_FD_STEPS for i in range(d) for sgn in (1, -1)]
        bfd = Batch(study, rows, study.controllers[0], PS_HORIZON_S, copies=len(steps), dtype=dtype)
        ref = {k: jnp.asarray(v) for k, v in reference_criteria(b.forward({k: np.exp(x0[i]) for i, k in
                                                                            enumerate(names)})).items()}
        ref_fd = {k: jnp.tile(v, len(steps)) for k, v in ref.items()}

        grads = jax.jit(lambda V, dyn, ref: per_turbine_value_and_grad(
            lambda v, dn, rf: b.turbine_risks(v, names, rf, spec, dyn=dn), V, dyn, ref))
        for label, point in PG_POINTS.items():
            x = np.log(point)
            _, G = grads(jnp.asarray(np.tile(x, (n, 1)), b.prep.dtype), b.dyn, ref)
            G = np.asarray(G, np.float64)
            X = np.array([x + sgn * h * np.eye(d)[i] for h, i, sgn in steps])
            tr = bfd.forward({k: np.exp(X[:, i]) for i, k in enumerate(names)})
            f = np.asarray(turbine_risk({k: jnp.asarray(v) for k, v in tr.items()}, ref_fd, spec, bfd.controller,
                                        PS_HORIZON_S), np.float64).reshape(len(steps), n).mean(axis=1)
            fd = {h: np.array([(f[2 * (j * d + i)] - f[2 * (j * d + i) + 1]) / (2 * h) for i in range(d)])
                  for j, h in enumerate(PG_FD_STEPS)}
            norms = np.linalg.norm(G, axis=1)
            est = {"mean": G.mean(axis=0), **{f"clip {c:g}": np.asarray(clipped_mean(jnp.asarray(G), c)) for c in PG_CLIPS},
                   "median": np.median(G, axis=0)}
            for e, g in est.items():
                row = {"dtype": dtype, "turbines": n, "point": label, **{k: point[i] for i, k in enumerate(names)},
                       "estimator": e,
                       **{f"d_{k}": float(g[i]) for i, k in enumerate(names)},
                       "norm_median": float(np.median(norms)), "norm_p90": float(np.quantile(norms, 0.9)),
                       "norm_max": float(norms.max())}
                for h, v in fd.items():
                    row[f"cos_fd{h:g}"] = float(g @ v / max(np.linalg.norm(g) * np.linalg.norm(v), 1e-300))
                    row.update({f"fd{h:g}_{k}": float(v[i]) for i, k in enumerate(names)})
                table.append(row)
            print(f"poorgrad: {dtype} {label}: {time.perf_counter() - t0:.0f} s", flush=True)
    pd.DataFrame(table).to_csv(out / "poorgrad.csv", index=False)


def _ps_best(records, rep):
    mine = [q for q in records if q["replica"] == rep and np.isfinite(q["value"])]
    return min(mine, key=lambda q: q["value"])["x"]


def run_poorstart(out: Path):
    """The poor-start check at every training size of ``PS_TRAIN_SIZES``, ``PS_REPS`` training batches
    each (the same held-out set): the trust-region gradient (plain mean of the turbines' gradients, and
    ``tune.turbine_clip = PS_CLIP``), at the smallest size also Adam and the smoothed gradient, and
    random search of the same budget in forward-equivalents (one seed per batch)."""
    from jaxwind.tuning import (RandomSearch, Replicas, TuneSpec, evaluate_designs, minimize_gradient_lockstep,
                                minimize_population_lockstep)

    t0 = time.perf_counter()
    spec = TuneSpec()
    study = load("ibc", duration_s=PS_HORIZON_S, eval_start_s=30.0, inputs=PS_INPUTS)
    names = PARAMETERS["ibc"]
    _, lo, hi = box_of(study, names)
    x0 = np.log([PS_START[n] for n in names])
    hold = rows_of(study, PS_HOLD, SEED + 12, held_out=True)
    runs, designs, meta_sizes = [], [("start", 0, -1, x0)], {}
    for n_train in PS_TRAIN_SIZES:
        batches = [rows_of(study, n_train, SEED + 11 + 1000 * k) for k in range(PS_REPS)]  # k = 0: the batch
        X0 = np.repeat(x0[None], PS_REPS, axis=0)
        variants = {"gradient (trust region)": {}, f"gradient (trust region, turbine clip {PS_CLIP:g})":
                    {"turbine_clip": PS_CLIP}}
        if n_train == min(PS_TRAIN_SIZES):
            variants["gradient (Adam, lr 0.15)"] = {"rule": "adam"}
            variants[f"gradient (trust region, smoothed {PS_SMOOTHING:g})"] = {"smoothing": PS_SMOOTHING}
        c_b = {}
        for lab, v in variants.items():
            reps = Replicas(study, batches, study.controllers[0], PS_HORIZON_S, names, spec, x0,
                            turbine_clip=v.get("turbine_clip", 0.0), smoothing=v.get("smoothing", 0.0))
            c_b[lab], t_f, t_g = timed_backward_cost(reps, X0)
            recs = minimize_gradient_lockstep(reps.value_and_grad, X0, lo, hi, PS_EVALS, rule=v.get("rule", "trust-region"),
                                              learning_rate=0.15, clip_norm=1.0, radius=0.5)
            runs.append(records_frame(recs, names, method=lab, train=n_train, fe_per_evaluation=1 + c_b[lab]))
            designs += [(lab, n_train, k, _ps_best(recs, k)) for k in range(PS_REPS)]
            if lab == "gradient (trust region)":
                plain = reps
            print(f"poorstart: {n_train} turbines, {lab}: {time.perf_counter() - t0:.0f} s", flush=True)
        budget = PS_EVALS * (1 + c_b["gradient (trust region)"])
        n_rand = int(np.floor(budget))
        opts = [RandomSearch(x0, lo, hi, plain.candidates,
                             seed=int(np.random.SeedSequence([SEED, 101, n_train, k]).generate_state(1)[0]))
                for k in range(PS_REPS)]
        recs = minimize_population_lockstep(opts, plain.values, n_rand, x0=x0)
        runs.append(records_frame(recs, names, method="random search", train=n_train, fe_per_evaluation=1.0))
        designs += [("random search", n_train, k, _ps_best(recs, k)) for k in range(PS_REPS)]
        meta_sizes[str(n_train)] = {"c_b": c_b, "budget_fe": budget, "random_evaluations": n_rand,
                                    "forward_s": t_f, "gradient_s": t_g}
    xs = np.array([d[3] for d in designs])
    risk, per = evaluate_designs(study, hold, study.controllers[0], PS_HORIZON_S, spec, xs, names, chunk=16)
    rng = np.random.default_rng(SEED)
    table = []
    for i, (lab, n_train, k, x) in enumerate(designs):
        row = {"design": lab, "train": n_train, "repetition": k, "held_out_risk": float(risk[i].mean()),
               "flagged": int((per[i]["flag_code"] > 0).sum()), **{n: float(np.exp(x[j])) for j, n in enumerate(names)}}
        if i:
            row.update(zip(("diff_vs_start", "ci_low", "ci_high"), paired(risk[i] - risk[0], rng)))
            ref = next(j for j, d in enumerate(designs) if d[0] == "gradient (trust region)" and d[1:3] == (n_train, k))
            row.update(zip(("diff_vs_trust_region", "ci_low_tr", "ci_high_tr"), paired(risk[i] - risk[ref], rng)))
        table.append(row)
    pd.DataFrame(table).to_csv(out / "poorstart.csv", index=False)
    pd.DataFrame(np.array(risk), index=[f"{d[0]}|{d[1]}|{d[2]}" for d in designs]).T.to_parquet(
        out / "poorstart_turbines.parquet", compression="zstd")  # held-out risk per turbine (column: design)
    pd.concat(runs, ignore_index=True).to_parquet(out / "poorstart_runs.parquet", compression="zstd")
    _json(out / "poorstart.json", {"sizes": meta_sizes, "wall_s": time.perf_counter() - t0, "train_sizes": PS_TRAIN_SIZES,
                                   "repetitions": PS_REPS, "hold": PS_HOLD, "evaluations": PS_EVALS,
                                   "horizon_s": PS_HORIZON_S, "start": PS_START, "smoothing": PS_SMOOTHING,
                                   "turbine_clip": PS_CLIP})
    print(f"poorstart: {time.perf_counter() - t0:.0f} s", flush=True)


# --------------------------------------------------------------------------------------------
# sweep: every method, every controller, budgets 17, 60, 200 forward-equivalents
# --------------------------------------------------------------------------------------------
SW_METHODS = ("gradient", "gradient-clip", "random", "cma-local", "cma-global", "mfo", "tpe")
SW_CLIP = 3.0  # tune.turbine_clip of "gradient-clip"
SW_CMA_LOCAL_SIGMA = 0.3  # log units: CMA-ES's initial step around the start ("cma-local")
SW_BUDGETS = (17, 60, 200)
SW_REPS, SW_TRAIN, SW_HOLD, SW_POP = 10, 16, 40, 8  # held-out x 8 designs per call = the candidates' batch
# the horizon that decides the design (issue 34): 600 s, the faults at their real durations inside it (the
# scenario's [inputs]: onsets 100-350 s, 100-200 s long). The stored sweep (sweep.json) says which horizon it
# ran at; until it is rerun it is the earlier 20 s one with the faults compressed to 4-8 s.
SW_HORIZON_S, SW_EVAL_START_S = 600.0, 60.0
SW_INPUTS = None  # None: the scenario's [inputs] (studies/tuning_benchmark.toml)


def _seed(*tags):
    return int(np.random.SeedSequence([SEED, *tags]).generate_state(1)[0])


def sweep_one(kind: str, methods=SW_METHODS):
    """Every method's ``SW_REPS`` runs on ``kind``; returns the per-run table and the per-turbine
    held-out risks of every incumbent."""
    study = load(kind, inputs=SW_INPUTS, duration_s=SW_HORIZON_S, eval_start_s=SW_EVAL_START_S)
    return compare_lockstep(kind, study, PARAMETERS[kind], methods, SW_REPS, SW_TRAIN, SW_HOLD, SW_POP, SW_HORIZON_S,
                            lambda cost: SW_BUDGETS, seed_tag=0)


def compare_lockstep(kind, study, names, methods, n_reps, n_train, n_hold, pop, horizon_s, budgets_of,
                     seed_tag: int = 0, gradient_evaluations=None):
    """``n_reps`` runs of every method of ``methods`` on the design ``names`` of ``study``, all runs of a
    method in lockstep (``Replicas``: each repetition its own training batch of ``n_train`` turbines and
    optimizer seed), the incumbent of each run recorded at each budget of ``budgets_of(cost)`` (in
    forward-equivalents; ``cost`` = 1 + the plain gradient's ``c_b``), every incumbent evaluated on
    one common held-out set of ``n_hold`` turbines. The gradient runs to the largest budget, or
    ``gradient_evaluations`` evaluations where given. Returns the per-run table, the per-turbine
    held-out risks and the run's measurements."""
    from jaxwind.tuning import (CMA, MFO, TPE, RandomSearch, Replicas, TuneSpec, evaluate_designs, incumbents,
                                minimize_gradient_lockstep, minimize_population_lockstep)

    spec = TuneSpec()
    x0, lo, hi = box_of(study, names)
    trains = [rows_of(study, n_train, _seed(1 + 10 * seed_tag, k)) for k in range(n_reps)]
    hold = rows_of(study, n_hold, _seed(2 + 10 * seed_tag), held_out=True)
    t0 = time.perf_counter()
    reps = Replicas(study, trains, study.controllers[0], horizon_s, names, spec, x0, candidates=pop)
    X0 = np.repeat(x0[None], n_reps, axis=0)
    c_b, t_f, t_g = timed_backward_cost(reps, X0)
    c_b_timing = dict(timed_backward_cost.last)
    budgets = tuple(float(b) for b in budgets_of(1.0 + c_b))
    setup_s = time.perf_counter() - t0
    big = max(budgets)
    found, walls, extra, c_b_variants = {}, {}, {}, {}
    for mi, m in enumerate(methods):
        t0 = time.perf_counter()
        if m in ("gradient", "gradient-clip"):
            run = reps if m == "gradient" else Replicas(study, trains, study.controllers[0], horizon_s, names, spec,
                                                        x0, candidates=pop, turbine_clip=SW_CLIP)
            cost = 1.0 + (c_b if m == "gradient" else timed_backward_cost(run, X0)[0])  # each variant its own c_b
            c_b_variants[m] = cost - 1.0
            n_eval = (int(gradient_evaluations) if gradient_evaluations else max(int(np.floor(big / cost + 1e-9)), 1))
            recs = minimize_gradient_lockstep(run.value_and_grad, X0, lo, hi, n_eval, rule="trust-region", radius=0.5)
        else:
            cost = 1.0
            make = {"random": lambda k: RandomSearch(x0, lo, hi, pop, _seed(3, mi, k)),
                    "cma-local": lambda k: CMA(x0, lo, hi, pop, _seed(3, mi, k), sigma=SW_CMA_LOCAL_SIGMA),
                    "cma-global": lambda k: CMA(x0, lo, hi, pop, _seed(3, mi, k), sigma=None),
                    "mfo": lambda k: MFO(x0, lo, hi, pop, _seed(3, mi, k), generations=int(big - 1) // pop),
                    "tpe": lambda k: TPE(x0, lo, hi, pop, _seed(3, mi, k))}[m]
            try:
                opts = [make(k) for k in range(n_reps)]
            except ImportError as exc:
                print(f"{kind}: {m} skipped ({exc})", flush=True)
                extra[m] = str(exc)
                continue
            recs = minimize_population_lockstep(opts, reps.values, int(np.floor(big + 1e-9)), x0=x0)
        walls[m] = time.perf_counter() - t0
        found[m] = (incumbents(recs, budgets, cost), cost)
        print(f"{kind}: {m} {walls[m]:.0f} s", flush=True)
    # every incumbent on the common held-out set
    keys = [(m, k, b) for m in found for k in range(n_reps) for b in budgets]
    xs = np.array([x0] + [found[m][0][(k, b)][0] for m, k, b in keys])
    t0 = time.perf_counter()
    chunk = max(n_reps * pop * n_train // n_hold - 1, 1)  # the candidates' batch shape: one compiled program
    risk, per = evaluate_designs(study, hold, study.controllers[0], horizon_s, spec, xs, names, chunk=chunk)
    hold_s = time.perf_counter() - t0
    rows = []
    for j, (m, k, b) in enumerate(keys, start=1):
        x, train_risk, n_eval = found[m][0][(k, b)]
        cost = found[m][1]
        rows.append({"controller": kind, "method": m, "repetition": k, "budget_fe": b,
                     "budget_multiple": round(b / budgets[0], 6), "evaluations": int(n_eval), "fe_used": float(n_eval * cost),
                     "fe_per_evaluation": float(cost),
                     "train_risk": float(train_risk), "held_out_risk": float(risk[j].mean()),
                     "start_held_out_risk": float(risk[0].mean()),
                     "flagged": int((per[j]["flag_code"] > 0).sum()),
                     "max_overspeed": float(np.nanmax(np.asarray(per[j]["max_overspeed"], float))),
                     "method_wall_s": walls[m], "c_b": c_b,
                     **{n: float(np.exp(x[i])) for i, n in enumerate(names)}})
    turb = pd.DataFrame({"controller": kind, "design": np.repeat(np.arange(len(xs)), risk.shape[1]),
                         "turbine": np.tile(np.arange(risk.shape[1]), len(xs)),
                         "risk": risk.reshape(-1).astype(np.float32)})
    meta = {"c_b": c_b, "c_b_by_variant": c_b_variants, "c_b_calls": 5, "forward_s": t_f, "gradient_s": t_g,
            "gradient_mode": reps.gradient_mode, "budgets_fe": list(budgets), "c_b_timing": c_b_timing,
            "setup_s": setup_s, "holdout_s": hold_s,
            "method_wall_s": walls, "skipped": extra, "names": list(names), "turbine_clip": SW_CLIP}
    return pd.DataFrame(rows), turb, meta


def sweep_summary(runs: pd.DataFrame, n_boot: int = 2000) -> pd.DataFrame:
    """Per controller, budget and method: the distribution of the held-out risk over the repetitions
    and the paired differences (by repetition: the same training batch) against the gradient and
    against the start, with 95 % bootstrap intervals."""
    out = []
    rng = np.random.default_rng(SEED)
    for (kind, b), g in runs.groupby(["controller", "budget_fe"], sort=False):
        piv = g.pivot(index="repetition", columns="method", values="held_out_risk")
        start = g.groupby("repetition").start_held_out_risk.first()
        for m in piv.columns:
            v = piv[m].dropna()
            row = {"controller": kind, "budget_fe": int(b), "method": m, "repetitions": int(v.size),
                   "mean": float(v.mean()), "median": float(v.median()), "q25": float(v.quantile(0.25)),
                   "q75": float(v.quantile(0.75)), "min": float(v.min()), "max": float(v.max()),
                   "better_than_start": int((v < start.loc[v.index] - 1e-12).sum())}
            row.update(zip(("diff_vs_start", "ci_low_start", "ci_high_start"), paired(v - start.loc[v.index], rng, n_boot)))
            if "gradient" in piv.columns and m != "gradient":
                d = (piv[m] - piv["gradient"]).dropna()
                row.update(zip(("diff_vs_gradient", "ci_low_gradient", "ci_high_gradient"), paired(d, rng, n_boot)))
            sel = g[g.method == m]
            row["mean_fe_used"] = float(sel.fe_used.mean())
            row["wall_s_per_run"] = float(sel.method_wall_s.iloc[0] / SW_REPS * min(1.0, b / max(SW_BUDGETS)))
            out.append(row)
    return pd.DataFrame(out)


def run_sweep(out: Path, kinds=("ibc", "mfo-pid", "adaptive-pid")):
    """The sweep of each controller of ``kinds`` (its files ``sweep_<kind>.*``), then the merged tables."""
    for kind in kinds:
        t0 = time.perf_counter()
        r, t, meta = sweep_one(kind)
        meta["wall_s"] = time.perf_counter() - t0
        meta["sizes"] = {"repetitions": SW_REPS, "train_turbines": SW_TRAIN, "held_out_turbines": SW_HOLD,
                         "population": SW_POP, "horizon_s": SW_HORIZON_S, "eval_start_s": SW_EVAL_START_S,
                         "budgets_fe": list(SW_BUDGETS), "cma_local_sigma": SW_CMA_LOCAL_SIGMA}
        r.to_parquet(out / f"sweep_{kind}.parquet", compression="zstd")
        t.to_parquet(out / f"sweep_{kind}_holdout_turbines.parquet", compression="zstd")
        _json(out / f"sweep_{kind}.json", meta)
        print(f"sweep {kind}: {meta['wall_s']:.0f} s", flush=True)
    merge_sweep(out)


def merge_sweep(out: Path):
    """``runs.parquet`` (every controller's runs), ``holdout_turbines.parquet``, ``sweep_summary.csv``
    and ``sweep.json`` from the controllers' files."""
    kinds = [k for k in CONTROLLERS if (out / f"sweep_{k}.parquet").exists()]
    if not kinds:
        return
    runs = pd.concat([pd.read_parquet(out / f"sweep_{k}.parquet") for k in kinds], ignore_index=True)
    runs.to_parquet(out / "runs.parquet", compression="zstd")
    pd.concat([pd.read_parquet(out / f"sweep_{k}_holdout_turbines.parquet") for k in kinds],
              ignore_index=True).to_parquet(out / "holdout_turbines.parquet", compression="zstd")
    sweep_summary(runs).to_csv(out / "sweep_summary.csv", index=False)
    metas = {k: json.loads((out / f"sweep_{k}.json").read_text()) for k in kinds}
    _json(out / "sweep.json", {**metas, "sizes": metas[kinds[0]]["sizes"]})
    for k in kinds:
        (out / f"sweep_{k}_holdout_turbines.parquet").unlink()


# --------------------------------------------------------------------------------------------
# the README section (from the stored files only)
# --------------------------------------------------------------------------------------------
def _ci(m, lo, hi, fmt=".3f"):
    return f"{m:+{fmt}} [{lo:+{fmt}}, {hi:+{fmt}}]"


def _verdict(lo, hi):
    return "lower" if hi < 0 else ("higher" if lo > 0 else "not different")


def poorgrad_reading(d: pd.DataFrame) -> list:
    """The README's text on the turbines' own gradients from ``poorgrad.csv``."""
    lines = [f"**The turbines' own gradients at the poor start** (`poorgrad.csv`: the first {int(d.turbines.iloc[0])}-turbine training "
             "batch of the poor-start case, at points along the gradient's path). Each turbine's gradient comes from "
             "the same backward pass (the turbines are independent); `norm` is the median, 90th percentile and "
             "largest of their norms (log units), and each estimator's cell the cosine with the central differences "
             "of the batch's objective at steps of 0.1 and 0.3 log units (1: the same direction, -1: the opposite):", ""]
    rows = []
    for (dtype, point), g in d.groupby(["dtype", "point"], sort=False):
        r0 = g.iloc[0]
        row = {"dtype": dtype, "point": point, "norm": f"{r0.norm_median:.3g} / {r0.norm_p90:.3g} / {r0.norm_max:.3g}"}
        for _, r in g.iterrows():
            row[r.estimator] = f"{r['cos_fd0.1']:+.2f} / {r['cos_fd0.3']:+.2f}"
        rows.append(row)
    lines += [markdown_table(pd.DataFrame(rows)), ""]
    worst = d.groupby("estimator")[["cos_fd0.1", "cos_fd0.3"]].min().min(axis=1)
    lines += ["Smallest cosine over the points and both steps, by estimator: " + ", ".join(
        f"{e} {v:+.2f}" for e, v in worst.items()) + ".", ""]
    return lines


def poorstart_reading(d: pd.DataFrame, meta: dict) -> list:
    """The README's poor-start text from ``poorstart.csv`` and ``poorstart.json``."""
    sizes = meta["sizes"]
    cbs = "; ".join(f"{n} turbines: " + ", ".join(f"{k.replace('gradient (', '').rstrip(')')} {v:.2f}"
                                                     for k, v in z["c_b"].items()) for n, z in sizes.items())
    lines = [f"**From a poor start** (`poorstart.csv`, `poorstart_turbines.parquet`): the IBC from kp "
             f"{meta['start']['kp']:g}, ki {meta['start']['ki']:g}, full-load turbulence (U(14, 24) m/s, class B), no "
             f"faults, {meta['horizon_s']:g} s; {meta['repetitions']} training batches at each size "
             f"({', '.join(str(n) for n in meta['train_sizes'])} turbines), one common held-out set of {meta['hold']} "
             f"turbines; {meta['evaluations']} gradient evaluations, and random search of the same budget in "
             f"forward-equivalents (" + ", ".join(f"{z['random_evaluations']} candidates at {n}" for n, z in sizes.items())
             + f"). Backward-pass costs in forward runs: {cbs}. *Turbine clip {meta['turbine_clip']:g}*: "
             f"`tune.turbine_clip = {meta['turbine_clip']:g}`, the robust mean of the turbines' own gradients "
             f"(`jaxwind.tuning.clipped_mean`); *smoothed {meta['smoothing']:g}*: `tune.smoothing`. Paired differences "
             "of the held-out risk to the start, per training batch, with 95 % bootstrap intervals over the held-out "
             "turbines:", ""]
    rows, verdict = [], []
    body = d[d.design != "start"]
    for (n, lab), g in body.groupby(["train", "design"], sort=False):
        g = g.sort_values("repetition")
        below = int((g.ci_high < 0).sum())
        rows.append({"training turbines": int(n), "design": lab, "held-out risk (mean)": g.held_out_risk.mean(),
                     "vs start, per batch": "; ".join(_ci(r.diff_vs_start, r.ci_low, r.ci_high) for r in g.itertuples()),
                     "below zero": f"{below} of {len(g)}",
                     "kp": "; ".join(f"{v:.3g}" for v in g.kp), "ki": "; ".join(f"{v:.3g}" for v in g.ki)})
        if lab == "gradient (trust region)" or lab.startswith("gradient (trust region, turbine clip"):
            verdict.append((int(n), lab, below, len(g)))
    start = d[d.design == "start"].held_out_risk.iloc[0]
    lines += [markdown_table(pd.DataFrame(rows), ".4g"), "",
              f"The start's held-out risk is {start:.4g}. The check of issue 22 (the gradient beats the start on the "
              "held-out turbines, the interval below zero), per training batch: " + "; ".join(
                  f"{lab} with {n} training turbines {k} of {m}" for n, lab, k, m in verdict) + ".", ""]
    return lines


def costs_reading(results_dir: Path) -> list:
    """The README's lines on ``costs.csv`` (c_b of each gradient variant in each mode)."""
    f = Path(results_dir) / "costs.csv"
    if not f.exists():
        return []
    d = pd.read_csv(f)
    if "mode" not in d:  # a file of the time before the forward mode
        d = d.assign(mode="reverse", values=2, c_b_cpu=np.nan, controller=d.controller)
    t = d[["controller", "values", "variant", "mode", "c_b", "c_b_cpu", "forward_s", "gradient_s", "load_avg_1min"]].rename(
        columns={"values": "design values", "c_b": "c_b (wall)", "c_b_cpu": "c_b (CPU)",
                 "forward_s": "forward (s, median)", "gradient_s": "value and gradient (s, median)",
                 "load_avg_1min": "load (1-min average)"})
    r = d.iloc[0]
    lines = [f"**What a gradient costs** (`costs.csv`; at the defaults, {int(r.turbines)} turbines, {r.horizon_s:g} s "
             f"under the faults): `c_b` is the median time of the value-and-gradient call over the median time of the "
             f"forward call, less one, {int(r.calls)} calls of each, interleaved, after compilation "
             "(`jaxwind.tuning.backward_cost`), in wall time and in the process's CPU time (the steadier figure on "
             "the shared 2-core machine, the load beside), measured for each variant and mode on its own (its "
             "forward in its own precision); the forward mode carries one tangent per design value beside the run, "
             "the reverse mode is one backward pass (each block and each step recomputed, `SimConfig.checkpoint`); "
             "the single calls are in the file:", "", markdown_table(t, ".3g"), ""]
    cpu = d.pivot_table(index=["controller", "variant"], columns="mode", values="gradient_cpu_s")
    wall = d.pivot_table(index=["controller", "variant"], columns="mode", values="gradient_s")
    if {"forward", "reverse"} <= set(cpu.columns):
        lines += ["The value-and-gradient call in forward mode over the same call in reverse mode, CPU time (wall "
                  "time in brackets): " + "; ".join(
                      f"{c} {v}: {r_.forward / r_.reverse:.2f} ({wall.loc[(c, v), 'forward'] / wall.loc[(c, v), 'reverse']:.2f})"
                      for (c, v), r_ in cpu.iterrows()) + ".", ""]
    return lines


def defaults_reading(results_dir: Path) -> list:
    """The README's lines on ``defaults/`` (``tune`` with its defaults from the poor start)."""
    dd = Path(results_dir) / "defaults"
    if not (dd / "tuned.json").exists():
        return []
    j = json.loads((dd / "tuned.json").read_text())
    meta = json.loads((dd / "meta.json").read_text())
    h = pd.read_csv(dd / "tune_history.csv")
    diffs = pd.read_csv(dd / "tune_differences.csv")
    gc, g = j["gradient_check"], h[(h.method == "gradient") & (h.phase == "step")]
    seg = lambda c: "the full gradient" if c["segment_s"] is None else f"segments of {c['segment_s']:g} s"  # noqa: E731
    cands = "; ".join(f"{c['gradient_dtype']}, {seg(c)}: cosine {c['cosine']:.3f}" for c in gc["candidates"])
    rows = [{"design": r.design, "against": r.against, "held-out difference": _ci(r.mean_difference, r.ci_low, r.ci_high),
             "verdict": _verdict(r.ci_low, r.ci_high)} for _, r in diffs.iterrows()]
    walls = ", ".join(f"{k} {v:.0f} s" for k, v in j["wall_s"].items())
    snr_min = j["gradient_options"]["snr_min"]
    snr_note = ("" if (g.snr >= snr_min).any() else f" (never at the threshold: the batch stopped at its largest size, "
                f"{j['train_samples']} turbines, with the gradient's noise above its signal)")
    ms = h[(h.method == "gradient") & h.phase.isin(["start", "multistart"])]
    snr_note += (f"; training risk of the start {ms.risk.iloc[0]:.3f}, of the best quasi-random design "
                 f"{ms.risk.min():.3f}, of the gradient's last incumbent "
                 f"{g[g.accepted.astype(bool)].risk.iloc[-1]:.3f} (on its final batch)")
    return [f"**`tune` with its defaults from a poor start** (`defaults/`: the files `jaxwind tune` writes; the IBC "
            f"from kp {meta['start']['kp']:g}, ki {meta['start']['ki']:g}, {meta['horizon_s']:g} s under the "
            f"scenario's faults at their real durations; at most {meta['train_samples']} training turbines, "
            f"{meta['holdout_samples']} held-out; {meta['iterations']} gradient evaluations and random search of "
            f"the same budget, {j['budget_fe']:.1f} forward-equivalents). The gradient started from the best of "
            f"{j['gradient_options']['starts']} designs (the start and quasi-random ones), at "
            + ", ".join(f"{k} {v:.3g}" for k, v in j["gradient_start"].items())
            + f"; its check against central differences on {gc['turbines']} turbines ({gc['fd_dtype']}, step "
            f"{gc['fd_step']:g} log units, threshold {gc['threshold']:g}): {cands}; it used {gc['gradient_dtype']}"
            f" with {seg(gc)}. "
            f"The training batch by the SNR rule (threshold {j['gradient_options']['snr_min']:g}): "
            + " -> ".join(str(int(v)) for v in g.train_turbines.drop_duplicates()) + " turbines; the SNR per step "
            + ", ".join(f"{v:.2f}" for v in g.snr) + snr_note + f". c_b {j['backward_cost_fe']:.2f} (median of "
            f"{j['backward_cost']['calls']} calls each). Wall times: {walls} (load {meta['load_avg_1min_start']:.1f} "
            f"at the start, {meta['load_avg_1min_end']:.1f} at the end). Held-out paired differences of the risk "
            "(95 % bootstrap intervals over the held-out turbines):", "", markdown_table(pd.DataFrame(rows)), ""]


def highdim_reading(results_dir: Path) -> list:
    """The README's lines on ``highdim/`` (issue 34's comparison on the scheduled IBC's 21 values)."""
    dd = Path(results_dir) / "highdim"
    if not (dd / "summary.csv").exists():
        return []
    sm, meta = pd.read_csv(dd / "summary.csv"), json.loads((dd / "meta.json").read_text())
    z, t = meta["sizes"], meta.get("c_b_timing", {})
    label = {"gradient": "gradient", "random": "random search", "cma-local": "CMA-ES", "tpe": "TPE"}
    rows = []
    for _, r in sm.iterrows():
        rows.append({"method": label.get(r.method, r.method), "budget": f"{r.budget_multiple:g}x ({r.budget_fe:.0f} FE)",
                     "held-out risk (mean over repetitions)": f"{r['mean']:.3f}",
                     "against the start": _ci(r.diff_vs_start, r.ci_low_start, r.ci_high_start),
                     "against the gradient at 1x": ("" if r.method == "gradient" else
                                                    _ci(r.diff_vs_gradient_1x, r.ci_low_gradient, r.ci_high_gradient)),
                     "repetitions the gradient is lower": ("" if r.method == "gradient" else
                                                           f"{int(r.gradient_lower)} of {int(r.repetitions)}")})
    others3 = sm[(sm.method != "gradient") & np.isclose(sm.budget_multiple, 3)]
    beaten = others3[others3.ci_low_gradient > 0]
    same = sm[(sm.method == "random") & np.isclose(sm.budget_multiple, 1)]
    g1 = sm[sm.method == "gradient"].iloc[0]
    goal = ("not measured (no 3x budget)" if others3.empty else
            "met: every other method at 3x is significantly worse" if len(beaten) == len(others3) else
            "not met: at 3x the gradient is significantly lower than " + (", ".join(label[m] for m in beaten.method)
                                                                       or "no method") + ", not than "
            + ", ".join(label[m] for m in others3.method if m not in set(beaten.method)))
    check = (f"the gradient against the start {_ci(g1.diff_vs_start, g1.ci_low_start, g1.ci_high_start)} "
             f"({_verdict(g1.ci_low_start, g1.ci_high_start)}); against random search of the same budget "
             + (_ci(-same.diff_vs_gradient_1x.iloc[0], -same.ci_high_gradient.iloc[0], -same.ci_low_gradient.iloc[0])
                + f" ({_verdict(-same.ci_high_gradient.iloc[0], -same.ci_low_gradient.iloc[0])})" if len(same) else "n/a"))
    walls = ", ".join(f"{label.get(k, k)} {v:.0f} s" for k, v in meta["method_wall_s"].items())
    return [f"**Where gradients should win: a design of {z['values']} values** (`highdim/`; "
            "`jaxwind.scheduled_ibc.ScheduledIBC`: the IBC's kp and ki each times a factor at 10 pitch nodes, and the "
            f"torque filter; the tuning risk over winds of 4-25 m/s, {z['horizon_s']:g} s under the scenario's faults "
            f"at their real durations; {z['repetitions']} repetitions, each its own {z['train_turbines']} training "
            f"turbines and optimizer seeds, all scored on one common set of {z['held_out_turbines']} held-out turbines). "
            f"The gradient: {z['gradient_evaluations']} trust-region evaluations from the default design in "
            f"{meta['gradient_mode']} mode, `c_b` {meta['c_b']:.2f} (wall; {t.get('c_b_cpu', float('nan')):.2f} in CPU "
            f"time; the median of {t.get('calls', 5)} timed calls on the lockstep batch of every repetition), so its "
            f"budget is {meta['budgets_fe'][0]:.0f} forward-equivalents; random search, CMA-ES (initial step "
            f"{SW_CMA_LOCAL_SIGMA} log units) and TPE at {', '.join(f'{m}x' for m in z['multiples'])} that budget, "
            f"their incumbents chosen on the training batch. Paired differences of the held-out risk over the "
            f"repetitions (Student-t 95 % intervals, n = {z['repetitions']}; negative: lower risk than the other):", "",
            markdown_table(pd.DataFrame(rows)), "",
            f"The held-out check: {check}. The goal, the gradient at 1x better than every other method at 3x: {goal}. "
            f"Wall times: {walls}; {meta['wall_s'] / 60:.0f} min in all (load {meta['load_avg_1min_start']:.1f} at the "
            f"start, {meta['load_avg_1min_end']:.1f} at the end).", ""]


def readme_section(results_dir: Path) -> str:
    """The README's tuning-benchmark text, from the files under ``results_dir`` only."""
    results_dir = Path(results_dir)
    timings = json.loads((results_dir / "timings.json").read_text()) if (results_dir / "timings.json").exists() else {}
    lines = []
    gc = results_dir / "gradcheck.csv"
    g = pd.read_csv(gc) if gc.exists() and gc.stat().st_size > 1 else pd.DataFrame()
    if not g.empty:
        lines += ["**Gradients over 600 s under the faults** (`gradcheck.csv`; 8 turbines, the tuning objective, "
                  "at the defaults and half a log unit above them). `cos FD` is the cosine between the float32 "
                  "gradient and central differences of the float64 objective (steps 0.01 and 0.1 in log units), "
                  "`cos64 FD` the same for the float64 gradient, `cos 64` between the float32 and the float64 "
                  "gradient of the same segment length, and `FD 0.01 vs 0.1` between the two central differences "
                  "(near 1 where the objective is smooth on the scale of a step):", ""]
        t = g.rename(columns={"segment_s": "segments (s)", "norm_float32": "norm", "cos_float32_float64": "cos 64",
                              "rel_err_float32": "rel. error vs float64", "cos_fd0.01": "cos FD 0.01",
                              "cos_fd0.1": "cos FD 0.1", "cos64_fd0.01": "cos64 FD 0.01", "cos64_fd0.1": "cos64 FD 0.1",
                              "cos_fd_steps": "FD 0.01 vs 0.1"})
        cols = [c for c in ["controller", "point", "segments (s)", "norm", "cos 64", "rel. error vs float64",
                            "cos FD 0.01", "cos FD 0.1", "cos64 FD 0.01", "cos64 FD 0.1", "FD 0.01 vs 0.1"]
                if c in t.columns]
        lines += [markdown_table(t[cols], ".3g"), ""]
        lines += _gradcheck_reading(g)
    sg = results_dir / "segments.csv"
    if sg.exists():
        d = pd.read_csv(sg)
        lines += [f"**Tuning at 600 s under the faults, full gradient against segments** (`segments.csv`; from the "
                  f"defaults, and the IBC also from the poor start kp {PS_START['kp']:g}, ki {PS_START['ki']:g}; "
                  f"{SEG_TRAIN} training turbines, {SEG_EVALS} gradient evaluations of the trust-region rule for "
                  f"each variant, {SEG_HOLD} held-out turbines; paired differences of the held-out risk with 95 % "
                  "bootstrap intervals):", ""]
        rows = []
        for _, r in d.iterrows():
            rows.append({"controller": r.controller, "from": r.get("from", "defaults"), "gradient": r.design,
                         "training risk": r.training_risk,
                         "held-out risk": r.held_out_risk, "flagged": int(r.flagged),
                         "vs start": "" if r.design == "start" else _ci(r.diff_vs_start, r.ci_low, r.ci_high),
                         "vs full": "" if r.design in ("start", "full") else _ci(r.diff_vs_full, r.ci_low_full,
                                                                                   r.ci_high_full),
                         **{k: r[k] for k in ("kp", "ki", "kd") if k in r and pd.notna(r[k])}})
        t = pd.DataFrame(rows)
        lines += [markdown_table(t.astype(object).where(t.notna(), ""), ".4g"), ""]  # no kd for the IBC
    pg = results_dir / "poorgrad.csv"
    if pg.exists():
        lines += poorgrad_reading(pd.read_csv(pg))
    ps = results_dir / "poorstart.csv"
    if ps.exists():
        lines += poorstart_reading(pd.read_csv(ps), json.loads((results_dir / "poorstart.json").read_text()))
    sw = results_dir / "sweep_summary.csv"
    if sw.exists():
        d = pd.read_csv(sw)
        meta = json.loads((results_dir / "sweep.json").read_text())
        z = meta["sizes"]
        cbs = ", ".join(f"{k} {v['c_b']:.2f}" for k, v in meta.items() if isinstance(v, dict) and "c_b" in v)
        lines += [f"**Budget sweep** (`runs.parquet`: one row per controller, method, repetition and budget; "
                  f"`sweep_summary.csv`): {z['repetitions']} repetitions per method, each with its own training "
                  f"batch of {z['train_turbines']} turbines and its own optimizer seed, every incumbent evaluated on "
                  f"one common held-out set of {z['held_out_turbines']} turbines; {z['horizon_s']:g} s runs (criteria "
                  f"from {z['eval_start_s']:g} s, the fault set randomised within the horizon); population "
                  f"{z['population']}; CMA-ES local: initial step {z['cma_local_sigma']:g} log units, global: a "
                  f"quarter of each side of the box. A gradient evaluation costs 1 + c_b forward-equivalents, c_b "
                  f"measured per controller ({cbs}). Mean held-out risk over the repetitions, and the paired "
                  "difference to the gradient with its 95 % bootstrap interval over the repetitions (negative: "
                  "the method is better than the gradient). The training risk a method minimises is an estimate "
                  "from its own batch, so a larger budget can fit that batch's noise (where the held-out risk "
                  "rises with the budget, it did):", ""]
        for kind, g in d.groupby("controller", sort=False):
            rows = []
            for m, gm in g.groupby("method", sort=False):
                row = {"method": m}
                for _, r in gm.iterrows():
                    cell = f"{r['mean']:.3f}"
                    if m != "gradient" and pd.notna(r.get("diff_vs_gradient", np.nan)):
                        cell += f" ({_ci(r.diff_vs_gradient, r.ci_low_gradient, r.ci_high_gradient)})"
                    else:
                        cell += f" (vs start {_ci(r.diff_vs_start, r.ci_low_start, r.ci_high_start)})"
                    row[f"{int(r.budget_fe)} fe"] = cell
                row["better than start (of reps, largest budget)"] = f"{int(gm.better_than_start.iloc[-1])}/{int(gm.repetitions.iloc[-1])}"
                rows.append(row)
            lines += [f"*{kind}*:", "", markdown_table(pd.DataFrame(rows)), ""]
            said = []
            for b, gb in g.groupby("budget_fe", sort=True):
                better = [r.method for _, r in gb.iterrows() if r.ci_high_start < 0]
                worse = [r.method for _, r in gb.iterrows() if r.ci_low_start > 0]
                said.append(f"at {int(b)} fe, better than the start (interval below zero): "
                            f"{', '.join(better) or 'none'}; worse: {', '.join(worse) or 'none'}")
            lines += [f"In words, {kind}: " + "; ".join(said) + ".", ""]
    lines += costs_reading(results_dir) + defaults_reading(results_dir) + highdim_reading(results_dir)
    missing = [name for name, f in (("gradcheck float64 half", "gradcheck_ibc_float64.json"),
                                    ("gradcheck of the MFO-PID", "gradcheck_mfo-pid_float32.json"),
                                    ("segments", "segments.csv"), ("poorstart", "poorstart.csv"),
                                    ("sweep", "sweep_summary.csv")) if not (results_dir / f).exists()]
    if missing:
        lines += ["Parts with no stored results yet (not run to the end on the shared machine): "
                  + ", ".join(missing) + ".", ""]
    if timings:
        lines += ["Wall times on the shared 2-core machine: " + ", ".join(
            f"{k[:-2]} {v / 60:.1f} min" for k, v in timings.items() if k.endswith("_s")) + ".", ""]
    return "\n".join(lines).rstrip() + "\n"


# --------------------------------------------------------------------------------------------
# costs: c_b of every gradient variant; defaults: `tune` with its defaults on a held-out poor start
# --------------------------------------------------------------------------------------------
CB_TURBINES, CB_CALLS = 16, 5
CB_VARIANTS = {"plain": {}, "clipped 3": {"turbine_clip": 3.0}, "smoothed 0.2": {"smoothing": 0.2},
               "float64": {"dtype": "float64"}, "segments 20 s": {"segment_s": 20.0}}
CB_MODES = ("forward", "reverse")  # every variant in both modes of the gradient (tune.gradient_mode)
CB_HIGHDIM_VARIANTS = ("plain",)  # the scheduled IBC's 21 values: the plain gradient in both modes
DF_TRAIN, DF_HOLD, DF_EVALS, DF_SEED = 32, 48, 10, 5


def _load_avg() -> float:
    return float(os.getloadavg()[0])


def _scheduled_study(horizon_s: float):
    """The benchmark's scenario with the gain-scheduled IBC (``jaxwind.scheduled_ibc``) as its controller."""
    from jaxwind import study as st

    doc = dict(st.read_toml(STUDY_FILE))
    doc["controllers"] = [{"kind": "jaxwind.scheduled_ibc:ScheduledIBC", "label": "ibc-scheduled"}]
    return dataclasses.replace(st.parse_study(doc, str(STUDY_FILE), base_dir=HERE), duration_s=float(horizon_s))


def _scheduled_names(study):
    from jaxwind.tuning import tunable_parameters

    return tuple(tunable_parameters(study.controllers[0].build(), study.torque_controller()))


def run_costs(out: Path, kinds=("ibc", "ibc-scheduled")):
    """``c_b`` of each variant of ``CB_VARIANTS`` in each mode of ``CB_MODES`` (the IBC's 2 values; the
    scheduled IBC's 21 values: ``CB_HIGHDIM_VARIANTS``), ``jaxwind.tuning.backward_cost``: the medians of
    ``CB_CALLS`` interleaved timed calls after compilation, wall and CPU time, on one batch of
    ``CB_TURBINES`` turbines at ``GC_HORIZON_S`` under the scenario's faults, at the defaults
    (``costs.csv``)."""
    from jaxwind.tuning import Replicas, TuneSpec, backward_cost

    out_rows = []
    for kind in kinds:
        study = _scheduled_study(GC_HORIZON_S) if kind == "ibc-scheduled" else load(kind, duration_s=GC_HORIZON_S)
        names = _scheduled_names(study) if kind == "ibc-scheduled" else PARAMETERS[kind]
        x0, _, _ = box_of(study, names)
        rows = [rows_of(study, CB_TURBINES, SEED + 31)]
        variants = {k: v for k, v in CB_VARIANTS.items() if kind != "ibc-scheduled" or k in CB_HIGHDIM_VARIANTS}
        for label, kw in variants.items():
            for mode in CB_MODES:
                t0 = time.perf_counter()
                reps = Replicas(study, rows, study.controllers[0], GC_HORIZON_S, names, TuneSpec(), x0,
                                gradient_mode=mode, **kw)
                X = x0[None]
                load0 = _load_avg()
                r = backward_cost(lambda: reps.forward(X), lambda: reps.value_and_grad(X), calls=CB_CALLS)
                out_rows.append({"controller": kind, "values": len(names), "variant": label, "mode": mode,
                                 "c_b": r["c_b"], "c_b_cpu": r["c_b_cpu"], "forward_s": r["forward_s"],
                                 "gradient_s": r["gradient_s"], "forward_cpu_s": r["forward_cpu_s"],
                                 "gradient_cpu_s": r["gradient_cpu_s"], "calls": r["calls"], "turbines": CB_TURBINES,
                                 "horizon_s": GC_HORIZON_S, "load_avg_1min": 0.5 * (load0 + _load_avg()),
                                 "forward_times_s": json.dumps([round(v, 4) for v in r["forward_times_s"]]),
                                 "gradient_times_s": json.dumps([round(v, 4) for v in r["gradient_times_s"]]),
                                 "wall_s": time.perf_counter() - t0})
                print(f"costs {kind} {label} {mode}: c_b {r['c_b']:.2f} (CPU {r['c_b_cpu']:.2f})", flush=True)
                pd.DataFrame(out_rows).to_csv(out / "costs.csv", index=False)


def run_defaults(out: Path):
    """``jaxwind.tuning.tune`` with its defaults (multi-start, gradient check, SNR-sized batch) on the IBC
    from the poor start at ``GC_HORIZON_S`` under the scenario's faults, against random search of the
    same budget, held-out turbines of their own (``defaults/``: the files ``tune`` writes)."""
    from jaxwind.tuning import TuneSpec, tune

    study = load("ibc", duration_s=GC_HORIZON_S)
    base = study.controllers[0]
    study = dataclasses.replace(study, controllers=[dataclasses.replace(base, values={**base.values, **PS_START})])
    spec = TuneSpec(parameters=("kp", "ki"), methods=("gradient", "random"), iterations=DF_EVALS,
                    train_samples=DF_TRAIN, holdout_samples=DF_HOLD, seed=DF_SEED, bootstrap=2000)
    load0 = _load_avg()
    res = tune(study, spec, out / "defaults", progress=True)
    meta = {"load_avg_1min_start": load0, "load_avg_1min_end": _load_avg(), "start": PS_START,
            "train_samples": DF_TRAIN, "holdout_samples": DF_HOLD, "iterations": DF_EVALS, "horizon_s": GC_HORIZON_S}
    _json(out / "defaults" / "meta.json", meta)
    return res


HD_METHODS = ("gradient", "random", "cma-local", "tpe")
HD_REPS, HD_TRAIN, HD_HOLD, HD_POP, HD_EVALS = 10, 16, 40, 8, 8
HD_MULTIPLES = (1, 3, 10)  # the other methods' budgets in units of the gradient's


def run_highdim(out: Path):
    """Issue 34's high-dimensional comparison: the 21 values of the gain-scheduled IBC
    (``jaxwind.scheduled_ibc``: kp and ki factors at 10 pitch nodes, the torque filter) at
    ``GC_HORIZON_S`` under the scenario's faults, winds across the operating range; ``HD_REPS``
    repetitions (each its own training batch and optimizer seeds) of the gradient (``HD_EVALS``
    trust-region evaluations from the default design, reverse mode) and of random search, CMA-ES and
    TPE at 1x, 3x and 10x the gradient's budget in forward-equivalents, every incumbent on one common
    held-out set (``highdim/runs.parquet``, ``highdim/holdout_turbines.parquet``,
    ``highdim/summary.csv``, ``highdim/meta.json``)."""
    study = _scheduled_study(GC_HORIZON_S)
    names = _scheduled_names(study)
    dd = out / "highdim"
    dd.mkdir(parents=True, exist_ok=True)
    load0, t0 = _load_avg(), time.perf_counter()
    runs, turb, meta = compare_lockstep("ibc-scheduled", study, names, HD_METHODS, HD_REPS, HD_TRAIN, HD_HOLD, HD_POP,
                                        GC_HORIZON_S, lambda cost: [m * HD_EVALS * cost for m in HD_MULTIPLES],
                                        seed_tag=1, gradient_evaluations=HD_EVALS)
    # the gradient ran to 1x only: its rows at the larger budgets repeat its 1x incumbent
    runs = runs[(runs.method != "gradient") | np.isclose(runs.budget_multiple, 1)].reset_index(drop=True)
    runs.to_parquet(dd / "runs.parquet", compression="zstd")
    turb.to_parquet(dd / "holdout_turbines.parquet", compression="zstd")
    highdim_summary(runs).to_csv(dd / "summary.csv", index=False)
    meta.update(load_avg_1min_start=load0, load_avg_1min_end=_load_avg(), wall_s=time.perf_counter() - t0,
                sizes={"repetitions": HD_REPS, "train_turbines": HD_TRAIN, "held_out_turbines": HD_HOLD,
                       "population": HD_POP, "gradient_evaluations": HD_EVALS, "multiples": list(HD_MULTIPLES),
                       "horizon_s": GC_HORIZON_S, "values": len(names)})
    _json(dd / "meta.json", meta)
    for f in ("tuned.json", "tune_history.csv", "tune_evaluation.csv", "tune_differences.csv", "tune_convergence.png"):
        (dd / f).unlink(missing_ok=True)  # the first look's files (one run of ``tune``), replaced by this
    return runs


def highdim_summary(runs: pd.DataFrame) -> pd.DataFrame:
    """Per method and budget multiple: the held-out risk over the repetitions, and the paired
    difference (by repetition: the same training batch and held-out set) against the gradient at 1x
    and against the start, with Student-t 95 % intervals over the repetitions (n = 10:
    ``jaxwind.analysis.small_sample_interval``) and the count of repetitions where the method is lower."""
    from jaxwind.analysis import small_sample_interval

    g1 = runs[(runs.method == "gradient") & np.isclose(runs.budget_multiple, 1)].set_index("repetition").held_out_risk
    out = []
    for (m, mult), g in runs.groupby(["method", "budget_multiple"], sort=False):
        v = g.set_index("repetition").held_out_risk
        start = g.set_index("repetition").start_held_out_risk
        row = {"method": m, "budget_multiple": float(mult), "budget_fe": float(g.budget_fe.iloc[0]),
               "repetitions": int(v.size), "mean": float(v.mean()), "median": float(v.median()),
               "min": float(v.min()), "max": float(v.max()), "mean_fe_used": float(g.fe_used.mean())}
        row.update(zip(("diff_vs_start", "ci_low_start", "ci_high_start"), small_sample_interval(v - start)))
        row["better_than_start"] = int((v < start - 1e-12).sum())
        if m != "gradient":
            d = (v - g1.loc[v.index]).to_numpy()
            row.update(zip(("diff_vs_gradient_1x", "ci_low_gradient", "ci_high_gradient"), small_sample_interval(d)))
            row["gradient_lower"] = int((d > 1e-12).sum())
        out.append(row)
    return pd.DataFrame(out)


# --------------------------------------------------------------------------------------------
def quick():
    """Tiny sizes for a smoke run."""
    global GC_TURBINES, GC_HORIZON_S, SEG_TRAIN, SEG_HOLD, SEG_EVALS, SEG_HORIZON_S
    global PS_TRAIN_SIZES, PS_REPS, PS_HOLD, PS_EVALS, PS_HORIZON_S, SW_REPS, SW_TRAIN, SW_HOLD, SW_BUDGETS, PG_TRAIN
    global HD_REPS, HD_TRAIN, HD_HOLD, HD_EVALS
    GC_TURBINES, GC_HORIZON_S = 2, 8.0
    SEG_TRAIN, SEG_HOLD, SEG_EVALS, SEG_HORIZON_S = 2, 2, 3, 8.0
    PS_TRAIN_SIZES, PS_REPS, PS_HOLD, PS_EVALS, PS_HORIZON_S = (2, 4), 2, 2, 3, 40.0
    SW_REPS, SW_TRAIN, SW_HOLD, SW_BUDGETS = 2, 2, 4, (5, 12)
    PG_TRAIN = 3
    HD_REPS, HD_TRAIN, HD_HOLD, HD_EVALS = 2, 2, 4, 2


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "tuning_benchmark")
    ap.add_argument("--parts", nargs="*", default=["gradcheck", "segments", "poorgrad", "poorstart", "sweep", "costs", "defaults",
                                                         "highdim"])
    ap.add_argument("--kinds", nargs="*", default=list(CONTROLLERS), choices=list(CONTROLLERS),
                    help="the controllers of the sweep (default all; 'merge' in --parts joins their stored files)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a smoke run, not for the results)")
    ap.add_argument("--dtype64", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        quick()
    args.out.mkdir(parents=True, exist_ok=True)
    timings_file = args.out / "timings.json"
    timings = {}
    gc_kinds = tuple(k for k in args.kinds if k != "adaptive-pid")
    if args.dtype64:  # the float64 half of gradcheck, in its own process (64-bit JAX)
        run_gradcheck(args.out, "float64", gc_kinds)
        return
    if "gradcheck" in args.parts:
        t0 = time.perf_counter()
        run_gradcheck(args.out, "float32", gc_kinds)
        env = {**os.environ, "JAX_ENABLE_X64": "1"}
        subprocess.run([sys.executable, __file__, "--out", str(args.out), "--dtype64", "--kinds", *gc_kinds]
                       + (["--quick"] if args.quick else []), env=env, check=True)
        timings["gradcheck_s"] = time.perf_counter() - t0
        gradcheck_table(args.out).to_csv(args.out / "gradcheck.csv", index=False)
        _merge_timings(timings_file, timings)
    for part, fn in (("segments", lambda o: run_segments(o, tuple(k for k in args.kinds if k != "adaptive-pid"))),
                     ("poorgrad", lambda o: _in_x64_process(o, "poorgrad-run", args.quick)),
                     ("poorgrad-run", run_poorgrad),
                     ("poorstart", run_poorstart),
                     ("costs", lambda o: _in_x64_process(o, "costs-run", args.quick)), ("costs-run", run_costs),
                     ("defaults", lambda o: _in_x64_process(o, "defaults-run", args.quick)),
                     ("defaults-run", run_defaults),
                     ("highdim", run_highdim),
                     ("sweep", lambda o: run_sweep(o, tuple(args.kinds)))):
        if part.endswith("-run") and part in args.parts:  # inside the 64-bit process: timed by its parent
            fn(args.out)
        elif part in args.parts:
            t0 = time.perf_counter()
            fn(args.out)
            name = part if part in ("poorstart", "poorgrad", "gradcheck", "costs", "defaults", "highdim") or len(args.kinds) == len(CONTROLLERS) else \
                part + "_" + "_".join(args.kinds)
            _merge_timings(timings_file, {f"{name}_s": time.perf_counter() - t0})
    if "merge" in args.parts:
        merge_sweep(args.out)


def _in_x64_process(out: Path, part: str, quick_sizes: bool):
    """Run ``part`` in a fresh process with 64-bit JAX (its float64 half; float32 arrays stay float32)."""
    env = {**os.environ, "JAX_ENABLE_X64": "1"}
    subprocess.run([sys.executable, __file__, "--out", str(out), "--parts", part] + (["--quick"] if quick_sizes else []),
                   env=env, check=True)


def _merge_timings(path: Path, new: dict):
    """Add ``new`` to the stored wall times (parts may run in separate processes)."""
    old = json.loads(path.read_text()) if path.exists() else {}
    _json(path, {**old, **new})


if __name__ == "__main__":
    main()
