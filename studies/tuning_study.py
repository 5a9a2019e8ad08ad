"""Gradient tuning of the adaptive PID and of the IBC against equal-budget baselines.

    python studies/tuning_study.py --out studies/results/tuning [--quick]

From ``studies/tuning_study.toml``: (1) the adaptive PID (lam, sigma0, sigma1, lD0) tuned by
gradient through the simulator, random search, CMA-ES and the paper's Moth-Flame Optimization, each
with the same budget of simulations on the same training batch, then evaluated on held-out turbines
with paired bootstrap intervals; (2) the same for the IBC's gains (kp, ki) as a cross-check that the
method is not specific to one law; (3) the choice of the objective, measured: the gradient method
with the plain objective (no saturation, no barrier, no clipping, fixed horizon) and without the
curriculum, against the objective of ``jaxwind.tuning``; (4) the peak memory of one gradient for 256
turbines over 600 s, in a fresh process. Writes one folder per part and ``summary.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from _common import markdown_table

HERE = Path(__file__).resolve().parent


def memory_probe(duration_s: float, n: int):
    """One gradient of the tuning objective (4 design values) for ``n`` turbines: peak RSS."""
    import jax
    import jax.numpy as jnp

    from jaxwind import study as st
    from jaxwind.tuning import Batch, TuneSpec, reference_criteria, risk

    study = st.load_study(HERE / "tuning_study.toml")
    study = dataclasses.replace(study, samples=n, duration_s=duration_s)
    rows = st.sample_inputs(study)
    b = Batch(study, rows, study.controllers[0], duration_s)
    names = ("lam", "sigma0", "sigma1", "lD0")
    x0 = jnp.log(jnp.array([float(getattr(b.controller, k)) for k in names]))
    vals = lambda x: {k: jnp.exp(x[i]) for i, k in enumerate(names)}
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(jax.jit(b.traced)(vals(x0))).items()}
    g = jax.jit(jax.grad(lambda x: risk(b.traced(vals(x)), ref, TuneSpec(), b.controller, duration_s)))
    t0 = time.perf_counter()
    out = g(x0).block_until_ready()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    g(x0).block_until_ready()
    second = time.perf_counter() - t0
    print(json.dumps({"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "first_s": first, "second_s": second, "grad": [float(v) for v in out]}))


def _table(df, cols=None):
    return markdown_table(df if cols is None else df[cols], ".4g")


def _part(title, res, spec):
    ev = res["evaluation"]
    finals = ev[ev.design.isin(["start"] + [f"{m}@100" for m in spec.methods])].copy()
    finals["design"] = finals.design.str.replace("@100", "", regex=False).replace({"start": "defaults"})
    d = res["differences"]
    d = d[d.against == "start"].assign(against="defaults")
    d2 = res["differences"][(res["differences"].design == "gradient@100") & (res["differences"].against != "start")]
    pars = res["parameters"]
    lines = [f"## {title}", "",
             f"Training: {res['train_samples']} turbines, horizons {res['horizons_s']} s (gradient), "
             f"budget {res['budget_simulations']:.1f} simulations of the training batch over the full horizon for "
             f"every method; held-out: {res['holdout_samples']} other turbines x {res['holdout_duration_s']:g} s. "
             f"Wall time per method (s): " + ", ".join(f"{k} {v:.0f}" for k, v in res["wall_s"].items()) + ".", "",
             "Held-out results of each method's best design (risk R: 3 x 0.987 = 2.96 at the defaults when no "
             "barrier is active; lower is better):", "",
             _table(finals, ["design", "risk", "mean_C1", "mean_C2", "mean_C3", "p95_C3", "max_overspeed",
                             "flagged"] + pars), "",
             "Paired differences of the held-out risk (per turbine, 95 % bootstrap intervals):", "",
             _table(pd_concat(d, d2), ["design", "against", "mean_difference", "ci_low", "ci_high", "better",
                                       "worse"]), ""]
    return "\n".join(lines)


OBJECTIVE_HEAD = ("## 3. The choice of the objective (gradient method, the adaptive PID)\n\n"
                  "Each trained with its own objective and judged on the held-out batch by the package's "
                  "(saturated, with barrier) risk:")


def _memory_lines(mem):
    return ["## 4. Memory", "",
            f"One gradient of the objective (4 design values) for {mem['n']} turbines x {mem['duration_s']:g} s, "
            f"checkpointed blocks, in a fresh process: peak RSS {mem['peak_rss_mb']:.0f} MB; {mem['first_s']:.0f} s "
            f"with compilation, {mem['second_s']:.0f} s after.", ""]


def _load(folder: Path) -> dict:
    """A finished part's results, from its files (so that a rerun of one part keeps the others)."""
    import pandas as pd

    res = json.loads((folder / "tuned.json").read_text())
    res["evaluation"] = pd.read_csv(folder / "tune_evaluation.csv")
    res["differences"] = pd.read_csv(folder / "tune_differences.csv")
    return res


def pd_concat(*dfs):
    import pandas as pd

    return pd.concat(dfs, ignore_index=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("studies/results/tuning"))
    ap.add_argument("--study", type=Path, default=HERE / "tuning_study.toml")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["adaptive", "ibc", "objective", "memory"])
    ap.add_argument("--memory-probe", nargs=2, type=float, metavar=("DURATION_S", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_probe:
        memory_probe(args.memory_probe[0], int(args.memory_probe[1]))
        return
    from jaxwind import study as st
    from jaxwind.controllers import IBC
    from jaxwind.tuning import tune

    study = st.load_study(args.study)
    spec = study.tune
    if args.quick:
        study = dataclasses.replace(study, duration_s=40.0, eval_start_s=5.0)
        spec = dataclasses.replace(spec, iterations=3, horizons_s=(20.0, 40.0), train_samples=4, holdout_samples=8,
                                   population=4, bootstrap=200)
    args.out.mkdir(parents=True, exist_ok=True)
    summary = ["# Tuning study", "",
               f"One command (`python studies/tuning_study.py`); the study file `studies/tuning_study.toml` "
               f"({study.duration_s:g} s, mean winds U({_inp(study, 'wind_speed')}), the paper's fault set randomised, "
               f"dtype {study.dtype}).", ""]
    timings = json.loads((args.out / "timings.json").read_text()) if (args.out / "timings.json").exists() else {}
    if "adaptive" in args.skip and (args.out / "adaptive-pid" / "tuned.json").exists():
        summary.append(_part(f"1. The adaptive PID ({study.controllers[0].label})", _load(args.out / "adaptive-pid"), spec))
    if "adaptive" not in args.skip:
        t0 = time.perf_counter()
        res = tune(study, spec, args.out / "adaptive-pid")
        timings["adaptive_s"] = time.perf_counter() - t0
        summary.append(_part(f"1. The adaptive PID ({study.controllers[0].label})", res, spec))
    if "ibc" in args.skip and (args.out / "ibc" / "tuned.json").exists():
        summary.append(_part("2. The IBC's gains (cross-check)", _load(args.out / "ibc"),
                             dataclasses.replace(spec, parameters=tuple(IBC.tunable))))
    if "ibc" not in args.skip:
        from jaxwind.study import ControllerSpec

        ibc_study = dataclasses.replace(study, controllers=(ControllerSpec("ibc", "ibc", {}),))
        # no curriculum for the IBC: over the study's first 150 and 300 s most fault windows (onsets
        # 100-350 s) have not begun, and the gains the short horizons chose went unstable under the
        # faults at 600 s (where the saturated criteria no longer pull back); see summary.md, part 2
        ibc_spec = dataclasses.replace(spec, controller="ibc", parameters=tuple(IBC.tunable), horizons_s=())
        t0 = time.perf_counter()
        res = tune(ibc_study, ibc_spec, args.out / "ibc")
        timings["ibc_s"] = time.perf_counter() - t0
        summary.append(_part("2. The IBC's gains (cross-check)", res, ibc_spec))
    if "objective" in args.skip and (args.out / "objective_choice.csv").exists():
        import pandas as pd

        summary += [OBJECTIVE_HEAD, "", _table(pd.read_csv(args.out / "objective_choice.csv")), ""]
    if "objective" not in args.skip:
        import pandas as pd

        variants = {
            "plain: no saturation, no barrier, no clipping, fixed horizon":
                dict(cap=1e9, w_barrier=0.0, clip_norm=1e9, horizons_s=(), flagged="criteria"),
            "no curriculum (fixed horizon)": dict(horizons_s=()),
            "the objective of jaxwind.tuning": {},
        }
        rows = []
        for name, change in variants.items():
            s = dataclasses.replace(spec, methods=("gradient",), **change)
            t0 = time.perf_counter()
            r = tune(study, s, None, progress=False, holdout_spec=dataclasses.replace(spec, methods=("gradient",)))
            ev = r["evaluation"].set_index("design")
            rows.append({"objective": name, "held-out risk": ev.loc["gradient@100", "risk"],
                         "defaults": ev.loc["start", "risk"],
                         "flagged": int(ev.loc["gradient@100", "flagged"]),
                         "non-finite gradients": int((~r["history"].finite_grad.fillna(True).astype(bool)).sum()),
                         "wall_s": time.perf_counter() - t0,
                         **{k: v for k, v in r["tuned"]["gradient"].items()}})
        table = pd.DataFrame(rows)
        timings["objective_s"] = float(table.wall_s.sum())
        table.to_csv(args.out / "objective_choice.csv", index=False)
        summary += [OBJECTIVE_HEAD, "", _table(table), ""]
    if "memory" in args.skip and "memory" in timings:
        summary += _memory_lines(timings["memory"])
    if "memory" not in args.skip:
        dur, n = (40.0, 16) if args.quick else (600.0, 256)
        out = subprocess.run([sys.executable, __file__, "--memory-probe", str(dur), str(n)],
                             capture_output=True, text=True, check=True)
        mem = json.loads(out.stdout.strip().splitlines()[-1])
        timings["memory"] = {**mem, "n": n, "duration_s": dur}
        summary += _memory_lines(timings["memory"])
    summary.append("Wall time: " + ", ".join(f"{k.replace('_s', '')} {v:.0f} s" for k, v in timings.items()
                                             if k.endswith("_s")) + ".")
    (args.out / "summary.md").write_text("\n".join(summary) + "\n")
    (args.out / "timings.json").write_text(json.dumps(timings, indent=2))
    print("\n".join(summary))


def _inp(study, name):
    d = study.inputs.get(name)
    return ", ".join(f"{a:g}" for a in d.args) if d is not None else "?"


if __name__ == "__main__":
    main()
