"""Rewrite (or check) the generated blocks of the README and of the docs pages.

Every block of README.md and of every docs page (``docs/**/*.md``) between the marker lines

    <!-- BEGIN generated: studies/X.py -->
    <!-- END generated: studies/X.py -->

is the output of ``readme_section(Path("studies/results/X"))`` of ``studies/X.py`` (the study script
reads only its stored files: no simulation, no compilation). A block may also name a docs generator,
a script that defines ``docs_section()`` instead (``docs/_gen/cli_reference.py``: the command-line
reference from the argument parser; ``docs/_gen/study_schema.py``: every table and key of a study
file from the schema); it reads the code, not stored results, in a fresh Python process (so that
what a plugin registered in this one never shows). On a docs page the relative links of a
block are rewritten to the page's place in the site, where ``studies/results/`` and ``examples/`` are
mirrored (``docs/_gen/hooks.py``), so the same block reads right in the README and on the page.

    python studies/readme.py            # rewrite every block of every page in place
    python studies/readme.py --check    # exit 1, naming every stale block, with a short diff
    python studies/readme.py --only studies/X.py   # rewrite (or --check) only that block
    python studies/readme.py --readme docs/results/speed.md   # only that page

The check also fails when a block's script does not exist, has no ``readme_section`` (nor
``docs_section``), its stored results folder is missing, or the function raises (a stored file it
reads is missing).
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
#: the pages with generated blocks, besides README.md: every Markdown page of the docs site
DOCS = "docs"
LINK = re.compile(r"(!?\[[^\]\n]*\]\()([^)\s]+)(\))")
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


def pages(root: Path = ROOT) -> list[Path]:
    """The files with generated blocks: README.md and every docs page (``docs/**/*.md``)."""
    root = Path(root).resolve()
    docs = sorted(p for p in (root / DOCS).rglob("*.md") if "_gen" not in p.relative_to(root / DOCS).parts) \
        if (root / DOCS).is_dir() else []
    return [root / "README.md"] + docs


def relink(text: str, page: Path, root: Path = ROOT) -> str:
    """A block's text with its relative links (written from the repository root, as in the README)
    pointing from ``page``'s place in the docs site: ``docs/X`` is ``X`` there, and every other
    repository path is mirrored under its own path (``docs/_gen/hooks.py``). Other pages: as it is."""
    root = Path(root).resolve()
    try:
        rel = Path(page).resolve().relative_to(root / DOCS)
    except ValueError:
        return text

    def fix(m):
        target = m.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
            return m.group(0)
        path, _, anchor = target.partition("#")
        site = path[len(DOCS) + 1:] if path.startswith(DOCS + "/") else path
        new = os.path.relpath(site, rel.parent.as_posix() or ".")
        if path.endswith("/"):
            new += "/"
        return m.group(1) + new + ("#" + anchor if anchor else "") + m.group(3)

    return LINK.sub(fix, text)


def generate(script: str, root: Path = ROOT, page: Path | None = None) -> str:
    """The text of the block of ``script`` (a path relative to root, e.g. studies/X.py), its links
    placed for ``page`` (a docs page; default: the README)."""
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
    docs_fn = getattr(module, "docs_section", None)
    if not callable(fn) and not callable(docs_fn):
        raise ReadmeError(f"{script}: defines no readme_section(results_dir) (nor docs_section())")
    if callable(fn) and not results_dir.is_dir():
        raise ReadmeError(f"{script}: its stored results {results_dir.relative_to(root)}/ are missing")
    if not callable(fn):
        text = _docs_section_fresh(path, root)
        return relink(text, page, root) if page is not None else text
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
    text = text.strip("\n") + "\n"
    return relink(text, page, root) if page is not None else text


def _docs_section_fresh(path: Path, root: Path) -> str:
    """``docs_section()`` of a docs generator, computed in a fresh Python process from the root: what
    it reads (the registered kinds, the parser) is jaxwind's own, never what a plugin registered in
    this process (the tests register theirs)."""
    import subprocess

    code = ("import importlib.util, sys\n"
            f"spec = importlib.util.spec_from_file_location('_docs_gen', {str(path)!r})\n"
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
            "sys.stdout.write(m.docs_section())\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root)] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True)
    script = path.relative_to(root).as_posix()
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise ReadmeError(f"{script}: docs_section failed: {last}")
    return proc.stdout.strip("\n") + "\n"


def render(readme_text: str, root: Path = ROOT, only=None, page: Path | None = None
           ) -> tuple[str, list[str], dict[str, str]]:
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
            new = generate(b.script, root, page)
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
            new = generate(b.script, root, readme)
        except ReadmeError as err:
            problems.append(str(err))
            continue
        if new != current:
            name = _name(readme, root)
            diff = list(difflib.unified_diff(current.splitlines(), new.splitlines(), name,
                                             f"{b.script}: readme_section", n=0, lineterm=""))
            shown = diff[:24] + ([f"... ({len(diff) - 24} more diff lines)"] if len(diff) > 24 else [])
            problems.append(f"stale block: {b.script} ({name} lines {b.start}-{b.stop + 1}); "
                            f"run `python studies/readme.py`\n" + "\n".join(shown))
    return problems


def _name(page: Path, root: Path) -> str:
    try:
        return Path(page).resolve().relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        return Path(page).name


def check_all(root: Path = ROOT, only=None) -> list[str]:
    """Problems of README.md and of every docs page: an empty list when every block is current."""
    return [p for page in pages(root) for p in check(page, root, only)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail when a block is stale; write nothing")
    parser.add_argument("--readme", type=Path, default=None,
                        help="only this page (default: README.md and every docs page)")
    parser.add_argument("--root", type=Path, default=ROOT, help="the repository root the scripts are in")
    parser.add_argument("--only", nargs="+", metavar="studies/X.py", help="rewrite (or check) only these blocks")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    targets = [args.readme] if args.readme is not None else pages(root)
    if args.check:
        problems = [p for t in targets for p in check(t, root, args.only)]
        for p in problems:
            print(p, file=sys.stderr)
        what = args.readme if args.readme is not None else f"{len(targets)} pages"
        if problems:
            print(f"{len(problems)} generated block(s) of {what} out of date or broken", file=sys.stderr)
            return 1
        print(f"{what}: every generated block is current")
        return 0
    status = 0
    for target in targets:
        text = target.read_text(encoding="utf-8")
        try:
            new, errors, _ = render(text, root, args.only, page=target)
        except ReadmeError as err:
            print(f"{target.name}: {err}", file=sys.stderr)
            status = 1
            continue
        if new != text:
            tmp = target.with_suffix(target.suffix + ".tmp")
            tmp.write_text(new, encoding="utf-8")
            tmp.replace(target)
            print(f"{target}: generated blocks rewritten")
        for e in errors:
            print(e, file=sys.stderr)
        status = status or (1 if errors else 0)
    if args.readme is not None and status == 0 and text == new:
        print(f"{args.readme}: unchanged")
    return status


if __name__ == "__main__":
    sys.exit(main())
