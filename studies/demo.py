"""The figures of ``jaxwind demo`` that the README quotes, stored so that the README can be checked.

    python studies/demo.py            # runs `jaxwind demo --out runs/demo` (about 10 s on an idle machine)

Stores ``metrics.json`` (the credible baseline) and ``metrics_as_published.json`` (the paper's plant)
of the demo in ``--results`` (default ``studies/results/demo``); ``readme_section`` writes the
README's paragraph on the demo from them.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from _common import fmt

HERE = Path(__file__).resolve().parent
FILES = ("metrics.json", "metrics_as_published.json")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/demo"), help="the demo's output folder")
    ap.add_argument("--results", type=Path, default=HERE / "results" / "demo")
    args = ap.parse_args(argv)
    from jaxwind.cli import main as cli

    if cli(["demo", "--out", str(args.out)]) != 0:
        raise SystemExit("jaxwind demo failed")
    args.results.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        shutil.copy(args.out / name, args.results / name)
    print(f"stored {', '.join(FILES)} in {args.results}")


def _figures(doc):
    m = doc["metrics"]
    share = m["time_at_rate_limit_s"] / m["eval_time_s"]
    return doc["C1"], doc["C2"], doc["C3"], share, m.get("wall_time_s", doc.get("wall_time_s"))


def readme_section(results_dir: Path) -> str:
    """The README's paragraph on ``jaxwind demo``, from the two stored ``metrics*.json``."""
    results_dir = Path(results_dir)
    base = json.loads((results_dir / "metrics.json").read_text())
    paper = json.loads((results_dir / "metrics_as_published.json").read_text())
    b1, b2, b3, bs, _ = _figures(base)
    p1, p2, p3, ps, _ = _figures(paper)

    def pct(x):
        return f"{100 * x:.2g} %" if x < 0.1 else f"{100 * x:.0f} %"

    return (
        "`jaxwind demo` (about 10 s) runs the credible baseline turbine under the actuator dynamic changes PW\n"
        "400-600 s, HL 700-900 s and HAC 1000-1200 s in full-load wind steps (16, 19, 15, 21, 17 m/s, 1,400 s)\n"
        "and writes `jaxwind-demo/demo.png` (wind, generator speed, pitch, power, and a 20 s zoom on the\n"
        "generator speed and torsion rate), `trajectory.csv` and `metrics.json`. It then runs the same case on\n"
        "the plant as the paper simulates it (fixed-gain IBC and constant-power torque law on the raw 100 Hz\n"
        "speed sensor) into `demo_as_published.png`, `trajectory_as_published.csv` and\n"
        "`metrics_as_published.json`, so that the finding of [the baseline turbine](docs/concepts/plant-and-baseline.md) stays visible:\n"
        f"measured (`python studies/demo.py`, stored in `studies/results/demo/`), C1 = {fmt(b1, 2)}, "
        f"C2 = {fmt(b2, 2)} rad/s, C3 = {b3 / 1e3:.0f} kW and the pitch at its rate limit {pct(bs)} of the time\n"
        f"(during the wind steps) for the baseline; C1 = {fmt(p1, 2)}, C2 = {fmt(p2, 2)} rad/s, "
        f"C3 = {p3 / 1e3:.0f} kW and {pct(ps)} at the rate\nlimit for the paper's plant."
    )


if __name__ == "__main__":
    main()
