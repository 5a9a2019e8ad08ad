"""The rotor-effective against the hub-point wind: what the torsion mode sees (the README's "Simulate
one turbine").

    python studies/rotor_average.py     # two `jaxwind simulate` runs at 20 m/s, class C, 600 s (seconds idle)

Runs ``jaxwind simulate --wind-speed 20 --turbulence C`` with the rotor-effective wind (the default)
and with ``--no-rotor-average`` (the hub point), the IBC baseline, seed 0, and stores both
``metrics.json`` in ``--results`` (default ``studies/results/rotor_average``); ``readme_section``
writes the README's sentence from them.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from _common import fmt

HERE = Path(__file__).resolve().parent
CASES = {"rotor_average": [], "hub_point": ["--no-rotor-average"]}
ARGS = ["--wind-speed", "20", "--turbulence", "C"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/rotor_average"))
    ap.add_argument("--results", type=Path, default=HERE / "results" / "rotor_average")
    args = ap.parse_args(argv)
    from jaxwind.cli import main as cli

    args.results.mkdir(parents=True, exist_ok=True)
    for name, extra in CASES.items():
        if cli(["simulate", *ARGS, *extra, "--out", str(args.out / name)]) != 0:
            raise SystemExit(f"jaxwind simulate failed ({name})")
        shutil.copy(args.out / name / "metrics.json", args.results / f"metrics_{name}.json")
    (args.results / "command.json").write_text(json.dumps({"args": ARGS, "cases": CASES}, indent=2))
    print(f"stored {args.results}")


def readme_section(results_dir: Path) -> str:
    """The sentence on the hub-point wind's C2, from the two stored ``metrics_*.json``."""
    results_dir = Path(results_dir)
    ra = json.loads((results_dir / "metrics_rotor_average.json").read_text())
    hp = json.loads((results_dir / "metrics_hub_point.json").read_text())
    return (f"`--no-rotor-average` gives the hub-point wind instead, whose fluctuations up to 50 Hz a real rotor "
            f"averages out and which here excite the torsion mode: C2 {fmt(hp['C2'], 2)} instead of {fmt(ra['C2'], 2)} "
            "rad/s at 20 m/s, class C, 600 s (the IBC baseline, seed 0; `python studies/rotor_average.py`, stored in "
            "`studies/results/rotor_average/`).")

if __name__ == "__main__":
    main()
