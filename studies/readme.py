"""Rewrite (or check) the README's generated blocks from the studies' stored results.

Every block of README.md between the marker lines

    <!-- BEGIN generated: studies/X.py -->
    <!-- END generated: studies/X.py -->

is the output of ``readme_section(Path("studies/results/X"))`` of ``studies/X.py`` (the study script
reads only its stored files: no simulation, no compilation).

    python studies/readme.py            # rewrite every block in place
    python studies/readme.py --check    # exit 1, naming every stale block, with a short diff
    python studies/readme.py --only studies/X.py   # rewrite (or --check) only that block

The check also fails when a block's script does not exist, has no ``readme_section``, its stored
results folder is missing, or ``readme_section`` raises (a stored file it reads is missing).
"""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import os
import re
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN = re.compile(r"^<!-- BEGIN generated: (?P<script>\S+) -->[ \t]*$")
END = "<!-- END generated: {script} -->"


@dataclass
class Block:
    """One generated block: the script it names and the line span of its content (between markers)."""

    script: str
    start: int  # index of the first content line (the line after BEGIN)
    stop: int  # index of the END line


class ReadmeError(Exception):
    """A generated block that cannot be produced (malformed markers, missing script or files)."""


def find_blocks(lines: list[str]) -> list[Block]:
    """The generated blocks of a README's lines; malformed markers raise ReadmeError."""
    blocks, i = [], 0
    while i < len(lines):
        m = BEGIN.match(lines[i].rstrip("\n"))
        if m is None:
            if lines[i].startswith("<!-- END generated:"):
                raise ReadmeError(f"line {i + 1}: END marker without a BEGIN: {lines[i].strip()}")
            i += 1
            continue
        script = m.group("script")
        end = END.format(script=script)
        for j in range(i + 1, len(lines)):
            s = lines[j].rstrip("\n")
            if s.strip() == end:
                blocks.append(Block(script, i + 1, j))
                i = j + 1
                break
            if BEGIN.match(s) or s.startswith("<!-- END generated:"):
                raise ReadmeError(f"line {i + 1}: block of {script} is not closed by '{end}' "
                                  f"before line {j + 1}")
        else:
            raise ReadmeError(f"line {i + 1}: block of {script} has no '{end}'")
    return blocks


def _load_script(path: Path):
    """Import a study script by path (studies/ on sys.path for ``from _common import ...``)."""
    studies_dir = str(path.parent)
    if studies_dir not in sys.path:
        sys.path.insert(0, studies_dir)
    name = f"_readme_study_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def generate(script: str, root: Path = ROOT) -> str:
    """The text of the block of ``script`` (a path relative to root, e.g. studies/X.py)."""
    root = Path(root).resolve()
    path = root / script
    if not path.is_file():
        raise ReadmeError(f"{script}: the script does not exist")
    results_dir = path.parent / "results" / path.stem
    try:
        module = _load_script(path)
    except Exception as err:  # noqa: BLE001 - report, don't crash the check
        raise ReadmeError(f"{script}: importing it failed: {type(err).__name__}: {err}") from err
    fn = getattr(module, "readme_section", None)
    if not callable(fn):
        raise ReadmeError(f"{script}: defines no readme_section(results_dir)")
    if not results_dir.is_dir():
        raise ReadmeError(f"{script}: its stored results {results_dir.relative_to(root)}/ are missing")
    cwd = os.getcwd()
    try:
        os.chdir(root)  # the relative path of the contract: Path("studies/results/X")
        text = fn(results_dir.relative_to(root))
    except FileNotFoundError as err:
        raise ReadmeError(f"{script}: a stored file is missing: {err}") from err
    except Exception as err:  # noqa: BLE001
        tb = traceback.format_exc(limit=-2).strip().splitlines()
        raise ReadmeError(f"{script}: readme_section failed: {type(err).__name__}: {err} "
                          f"({tb[-3].strip() if len(tb) >= 3 else ''})") from err
    finally:
        os.chdir(cwd)
    if not isinstance(text, str):
        raise ReadmeError(f"{script}: readme_section returned {type(text).__name__}, not str")
    return text.strip("\n") + "\n"


def render(readme_text: str, root: Path = ROOT, only=None) -> tuple[str, list[str], dict[str, str]]:
    """(the README with every block regenerated (only those of the scripts ``only`` when given), the
    errors, {script: old block text})."""
    lines = readme_text.splitlines(keepends=True)
    blocks = find_blocks(lines)
    errors, old = [], {}
    out, pos = [], 0
    for b in blocks:
        out.extend(lines[pos:b.start])
        current = "".join(lines[b.start:b.stop])
        old[b.script] = current
        if only and b.script not in only:
            out.append(current)
            pos = b.stop
            continue
        try:
            new = generate(b.script, root)
        except ReadmeError as err:
            errors.append(str(err))
            new = current
        out.append(new)
        pos = b.stop
    out.extend(lines[pos:])
    return "".join(out), errors, old


def check(readme: Path, root: Path = ROOT, only=None) -> list[str]:
    """Problems of the README against the stored results: an empty list when every block (of the
    scripts ``only``, when given) is current."""
    text = readme.read_text(encoding="utf-8")
    try:
        lines = text.splitlines(keepends=True)
        blocks = find_blocks(lines)
    except ReadmeError as err:
        return [f"{readme.name}: {err}"]
    problems = []
    for b in blocks:
        if only and b.script not in only:
            continue
        current = "".join(lines[b.start:b.stop])
        try:
            new = generate(b.script, root)
        except ReadmeError as err:
            problems.append(str(err))
            continue
        if new != current:
            diff = list(difflib.unified_diff(current.splitlines(), new.splitlines(), "README.md",
                                             f"{b.script}: readme_section", n=0, lineterm=""))
            shown = diff[:24] + ([f"... ({len(diff) - 24} more diff lines)"] if len(diff) > 24 else [])
            problems.append(f"stale block: {b.script} (README.md lines {b.start}-{b.stop + 1}); "
                            f"run `python studies/readme.py`\n" + "\n".join(shown))
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail when a block is stale; write nothing")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--root", type=Path, default=ROOT, help="the repository root the scripts are in")
    parser.add_argument("--only", nargs="+", metavar="studies/X.py", help="rewrite (or check) only these blocks")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    if args.check:
        problems = check(args.readme, root, args.only)
        for p in problems:
            print(p, file=sys.stderr)
        if problems:
            print(f"{len(problems)} generated block(s) of {args.readme} out of date or broken",
                  file=sys.stderr)
            return 1
        print(f"{args.readme}: every generated block is current")
        return 0
    text = args.readme.read_text(encoding="utf-8")
    try:
        new, errors, _ = render(text, root, args.only)
    except ReadmeError as err:
        print(f"{args.readme.name}: {err}", file=sys.stderr)
        return 1
    if new != text:
        tmp = args.readme.with_suffix(args.readme.suffix + ".tmp")
        tmp.write_text(new, encoding="utf-8")
        tmp.replace(args.readme)
        print(f"{args.readme}: generated blocks rewritten")
    else:
        print(f"{args.readme}: unchanged")
    for e in errors:
        print(e, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
