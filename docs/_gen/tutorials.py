"""Render the tutorials (jupytext percent scripts in docs/tutorials/) as docs pages with their output.

Each tutorial ``docs/tutorials/NAME.py`` is a plain Python script in jupytext's percent format
(``# %%`` code cells, ``# %% [markdown]`` text cells): ``python docs/tutorials/NAME.py`` runs it,
``jupytext --to notebook`` opens it as a notebook. Its page ``docs/tutorials/NAME.md`` is the script's
cells in order, each code cell followed by what it printed and the figures it drew (PNG files in
``docs/tutorials/NAME_files/``), produced by running the cells here, at full size:

    python docs/_gen/tutorials.py                 # run every tutorial and rewrite its page and figures
    python docs/_gen/tutorials.py rosco sensitivity   # only these
    python docs/_gen/tutorials.py --check         # exit 1 when a page's text or code differs from its script

``--check`` (run by ``tests/test_docs.py``) compares each page without its outputs to the script's
cells, so a page never shows code or text its script does not have; it does not run anything.
``JAXWIND_TUTORIAL_SMALL=1`` makes every tutorial run on small sizes (the tests' setting) and
``JAXWIND_TUTORIAL_OUT`` is where they write their runs (default ``tutorial-runs/``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DIR = ROOT / "docs" / "tutorials"
#: the tutorials, in the order of the site's navigation
TUTORIALS = ("fault_tolerance", "sensitivity", "tuning", "dlc_turbsim", "rosco")
CELL = re.compile(r"^# %%(?P<rest>.*)$")
OUTPUT_OPEN, OUTPUT_CLOSE = "<!-- output -->", "<!-- /output -->"


def cells(text: str) -> list[tuple[str, str]]:
    """The (kind, source) cells of a percent script: kind ``markdown`` (the comment marks removed)
    or ``code``; the lines before the first cell marker (the jupytext header) are left out."""
    out, kind, buf, seen = [], None, [], False
    for line in text.splitlines():
        m = CELL.match(line)
        if m:
            if seen:
                out.append((kind, buf))
            kind = "markdown" if "[markdown]" in m.group("rest") else "code"
            buf, seen = [], True
            continue
        if seen:
            buf.append(line)
    if seen:
        out.append((kind, buf))
    result = []
    for kind, lines in out:
        if kind == "markdown":
            lines = [ln[2:] if ln.startswith("# ") else ln[1:] if ln.startswith("#") else ln for ln in lines]
        src = "\n".join(lines).strip("\n")
        if src:
            result.append((kind, src))
    return result


def page(name: str, outputs=None) -> str:
    """The Markdown page of tutorial ``name``; ``outputs`` {code cell index: (printed text, [figure
    paths relative to docs/tutorials])} from a run, or ``None`` for the page without outputs."""
    script = DIR / f"{name}.py"
    parts = []
    code_index = 0
    for kind, src in cells(script.read_text(encoding="utf-8")):
        if kind == "markdown":
            parts.append(src)
            if not parts[:-1]:  # after the title: where the script is and how to run it
                parts.append(f"This page is the script [`docs/tutorials/{name}.py`]({name}.py), run: every "
                             f"code cell below is followed by what it printed and drew. Run it yourself from "
                             f"the repository's root with `python docs/tutorials/{name}.py`, or open it as a "
                             f"notebook (`jupytext --to notebook docs/tutorials/{name}.py`). "
                             f"`JAXWIND_TUTORIAL_SMALL=1` runs it on small sizes in seconds.")
            continue
        block = f"```python\n{src}\n```"
        if outputs is not None and code_index in outputs:
            text, figures = outputs[code_index]
            extra = []
            if text.strip():
                extra.append("```text\n" + text.rstrip() + "\n```")
            extra += [f"![output of the cell above]({f})" for f in figures]
            if extra:
                block += "\n\n" + OUTPUT_OPEN + "\n\n" + "\n\n".join(extra) + "\n\n" + OUTPUT_CLOSE
        parts.append(block)
        code_index += 1
    return "\n\n".join(parts) + "\n"


def strip_outputs(md: str) -> str:
    """A page without its output blocks (what ``page(name)`` gives without a run)."""
    return re.sub(r"\n\n" + re.escape(OUTPUT_OPEN) + r"\n.*?\n" + re.escape(OUTPUT_CLOSE), "", md, flags=re.S)


def run(name: str):
    """Execute tutorial ``name`` cell by cell in one namespace (from the repository root, the
    matplotlib Agg backend); returns {code cell index: (printed text, [figure files])}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = DIR / f"{name}_files"
    fig_dir.mkdir(exist_ok=True)
    for old in fig_dir.glob("*.png"):
        old.unlink()
    script = DIR / f"{name}.py"
    ns = {"__name__": "__main__", "__file__": str(script)}
    outputs = {}
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        code_cells = [src for kind, src in cells(script.read_text(encoding="utf-8")) if kind == "code"]
        for i, src in enumerate(code_cells):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                exec(compile(src, f"{script.name} (cell {i + 1})", "exec"), ns)  # noqa: S102 - our own tutorial
            figures = []
            for k, num in enumerate(plt.get_fignums()):
                path = fig_dir / f"cell{i + 1:02d}_{k + 1}.png"
                plt.figure(num).savefig(path, dpi=90, bbox_inches="tight")
                figures.append(path.relative_to(DIR).as_posix())
            plt.close("all")
            outputs[i] = (buf.getvalue(), figures)
    finally:
        os.chdir(cwd)
    return outputs


def check(names=TUTORIALS) -> list[str]:
    """Problems: a tutorial without its page, or a page whose text or code is not its script's."""
    problems = []
    for name in names:
        md = DIR / f"{name}.md"
        if not (DIR / f"{name}.py").is_file():
            problems.append(f"docs/tutorials/{name}.py is missing")
            continue
        if not md.is_file():
            problems.append(f"docs/tutorials/{name}.md is missing: run `python docs/_gen/tutorials.py {name}`")
            continue
        text = md.read_text(encoding="utf-8")
        if strip_outputs(text) != page(name):
            problems.append(f"docs/tutorials/{name}.md differs from its script: run `python docs/_gen/tutorials.py {name}`")
        for fig in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
            if not (DIR / fig).is_file():
                problems.append(f"docs/tutorials/{name}.md: figure {fig} is missing")
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"tutorials to render (default: all of {', '.join(TUTORIALS)})")
    parser.add_argument("--check", action="store_true", help="compare the pages with the scripts; run nothing")
    args = parser.parse_args(argv)
    names = args.names or list(TUTORIALS)
    bad = [n for n in names if n not in TUTORIALS]
    if bad:
        parser.error(f"unknown tutorial(s) {bad}; choose from {list(TUTORIALS)}")
    if args.check:
        problems = check(names)
        for p in problems:
            print(p, file=sys.stderr)
        print("tutorial pages: " + ("out of date" if problems else "current"))
        return 1 if problems else 0
    for name in names:
        t0 = time.perf_counter()
        outputs = run(name)
        (DIR / f"{name}.md").write_text(page(name, outputs), encoding="utf-8")
        print(f"docs/tutorials/{name}.md: rendered in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
