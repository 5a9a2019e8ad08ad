"""Two programs of the engine against each other, in one session: the study benchmark's scan of one
chunk (``studies/bench_study.py --ablate full:TURBINES``) run from two commits in turn.

    python studies/bench_ab.py --column noise_draws --side "per step=ac1de01" --side "per block=853ef1c" \
        --controllers adaptive-pid --rounds 3 --out studies/results/bench_study/noise_per_step_ab.csv
    python studies/bench_ab.py --column validity_test --side "in each select=88b2148" --side "once=8d8a5b1" \
        --controllers ibc adaptive-pid --rounds 3 --out studies/results/bench_study/validity_once_ab.csv

Each commit is checked out in a temporary ``git worktree`` and its own ``studies/bench_study.py`` runs
with that commit's package first on the path, the sides alternating round after round (A, B, A, B,
...) so that the machine's drift reaches both alike; every run compiles cold (a new persistent cache
folder) and keeps the fastest of its repeats. The rows of each run's ``ablation.csv`` are stored
with the side's label in ``--column``, its ``commit``, the ``round`` and the ``run_order``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


def _worktree(commit: str, parent: Path) -> Path:
    path = parent / f"wt_{commit}"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), commit], check=True,
                   capture_output=True, text=True)
    return path


def run_side(tree: Path, controllers, turbines: int, duration: float, out: Path) -> Path:
    """One run of ``tree``'s study benchmark: its ablation table (``out/ablation.csv``)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(tree / "studies" / "bench_study.py"), "--ablate", f"full:{turbines}", "--duration",
           str(duration), "--controllers", *controllers, "--results", str(out)]
    res = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{tree.name}: the study benchmark failed:\n{res.stderr[-3000:]}")
    return out / "ablation.csv"


def main():
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--column", required=True, help="the name of the column that labels the two sides")
    ap.add_argument("--side", action="append", required=True, metavar="LABEL=COMMIT", help="a side (give two)")
    ap.add_argument("--controllers", nargs="+", default=["ibc", "adaptive-pid"])
    ap.add_argument("--turbines", type=int, default=500)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=3, help="runs of each side, alternating (default 3)")
    ap.add_argument("--out", required=True, help="the CSV to write")
    args = ap.parse_args()
    sides = [tuple(s.split("=", 1)) for s in args.side]
    if len(sides) != 2 or any(len(s) != 2 for s in sides):
        ap.error("give two --side LABEL=COMMIT")
    with tempfile.TemporaryDirectory(prefix="jaxwind_ab_") as tmp:
        tmp = Path(tmp)
        trees = {commit: _worktree(commit, tmp) for _, commit in sides}
        try:
            rows, order = [], 0
            for r in range(1, args.rounds + 1):
                for label, commit in sides:
                    order += 1
                    print(f"round {r}: {label} ({commit})", flush=True)
                    table = pd.read_csv(run_side(trees[commit], args.controllers, args.turbines, args.duration,
                                                 tmp / f"run_{order}"))
                    table.insert(0, "run_order", order)
                    table.insert(0, "round", r)
                    table.insert(0, "commit", commit)
                    table.insert(0, args.column, label)
                    rows.append(table)
        finally:
            for tree in trees.values():
                subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], capture_output=True)
    ab = pd.concat(rows, ignore_index=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    ab.to_csv(args.out, index=False)
    print(ab[[args.column, "commit", "round", "controller", "cpu_us_per_turbine_step", "hlo_fusions"]].to_string(index=False))
    print(f"stored {args.out}")


if __name__ == "__main__":
    main()
