"""The documentation is tested like code: the site builds with ``mkdocs build --strict`` (a broken
link, anchor or API reference fails), every tutorial runs on small sizes and its page shows its own
script, the command-line reference names every option of the parser and nothing else, every
``jaxwind`` command shown in the docs uses options that exist, and the README is a short front page
whose links resolve."""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def _module(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


tutorials = _module("_docs_tutorials", DOCS / "_gen" / "tutorials.py")
cli_reference = _module("_docs_cli_reference", DOCS / "_gen" / "cli_reference.py")


def _pages():
    return [ROOT / "README.md"] + sorted(p for p in DOCS.rglob("*.md") if "_gen" not in p.parts)


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


# ------------------------------------------------------------------------------------------------
# the site
# ------------------------------------------------------------------------------------------------
def test_mkdocs_build_strict(tmp_path):
    for name in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python"):
        pytest.importorskip(name, reason="the docs tools (the test and docs extras)")
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
                           "-d", str(site)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-6000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-6000:]
    html = (site / "reference" / "cli" / "index.html").read_text()
    assert "--wind-speed" in html and "--dask-scheduler" in html
    api = (site / "reference" / "api" / "index.html").read_text()
    assert "jaxwind.simulate" in api and "Simulate a batch of turbines" in api  # the docstrings rendered
    for name in tutorials.TUTORIALS:
        page = (site / "tutorials" / name / "index.html").read_text()
        assert "<img" in page, f"the tutorial {name} has no figure on its page"
    assert (site / "studies" / "results" / "dlc12" / "dlc.png").is_file()  # the mirrored stored results
    assert (site / "MODEL" / "index.html").is_file()
    assert not any(site.rglob("*.parquet"))


def test_model_spec_is_the_shared_one():
    shared = ROOT.parent / "shared" / "spec" / "MODEL.md"
    if not shared.is_file():
        pytest.skip("../shared/spec/MODEL.md is not beside this clone")
    assert (DOCS / "MODEL.md").read_bytes() == shared.read_bytes()


def test_every_page_is_in_the_nav():
    yaml = pytest.importorskip("yaml")

    class _Loader(yaml.SafeLoader):
        pass

    _Loader.add_multi_constructor("", lambda loader, suffix, node: None)
    config = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=_Loader)

    def walk(nav):
        for item in nav:
            if isinstance(item, str):
                yield item
            elif isinstance(item, dict):
                for v in item.values():
                    yield from ([v] if isinstance(v, str) else walk(v))

    in_nav = set(walk(config["nav"]))
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md") if "_gen" not in p.parts}
    assert pages == in_nav, (sorted(pages - in_nav), sorted(in_nav - pages))


# ------------------------------------------------------------------------------------------------
# the tutorials
# ------------------------------------------------------------------------------------------------
def test_tutorial_pages_show_their_scripts():
    assert tutorials.check() == []


@pytest.mark.parametrize("name", tutorials.TUTORIALS)
def test_tutorial_is_a_jupytext_percent_script(name):
    jupytext = pytest.importorskip("jupytext")
    nb = jupytext.read(DOCS / "tutorials" / f"{name}.py")
    ours = [(k, s) for k, s in tutorials.cells((DOCS / "tutorials" / f"{name}.py").read_text())]
    theirs = [("markdown" if c.cell_type == "markdown" else "code", c.source.strip("\n")) for c in nb.cells
              if c.source.strip()]
    assert [k for k, _ in ours] == [k for k, _ in theirs]
    assert [s for k, s in ours if k == "code"] == [s for k, s in theirs if k == "code"]
    assert ours[0][0] == "markdown" and ours[0][1].startswith("# ")


@pytest.mark.parametrize("name", tutorials.TUTORIALS)
def test_tutorial_runs_on_small_sizes(name, tmp_path):
    """Each tutorial as a user runs it (``python docs/tutorials/NAME.py`` from the root), small."""
    env = {**os.environ, "JAXWIND_TUTORIAL_SMALL": "1", "JAXWIND_TUTORIAL_OUT": str(tmp_path), "MPLBACKEND": "Agg",
           "PYTHONPATH": str(ROOT)}
    env.pop("JAX_ENABLE_X64", None)  # a user's default (the tests' conftest sets it for the in-process tests)
    proc = subprocess.run([sys.executable, str(DOCS / "tutorials" / f"{name}.py")], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    assert list((tmp_path / name).glob("*.png")), f"{name} saved no figure"


# ------------------------------------------------------------------------------------------------
# the command line
# ------------------------------------------------------------------------------------------------
def _parser_options():
    _, subs, _ = cli_reference.commands()
    return {name: {s for a in sp._actions if not isinstance(a, argparse._HelpAction) for s in a.option_strings}
            | {a.dest for a in sp._actions if not a.option_strings}
            for name, sp in subs.items()}


def _documented_options():
    text = (DOCS / "reference" / "cli.md").read_text()
    out, current = {}, None
    for line in text.splitlines():
        m = re.match(r"^## jaxwind (\S+)$", line)
        if m:
            current = out.setdefault(m.group(1), set())
            continue
        if current is not None and line.startswith("| `"):
            first = line.split(" | ")[0].lstrip("| ")
            current.update(re.findall(r"`([^`]+)`", first))
    return out


def test_cli_reference_documents_every_option_and_only_those():
    parser, documented = _parser_options(), _documented_options()
    assert set(documented) == set(parser), (set(parser) ^ set(documented))
    for command, options in parser.items():
        assert documented[command] == options, (command, sorted(options - documented[command]),
                                                sorted(documented[command] - options))


def test_every_jaxwind_command_shown_uses_real_options():
    """Each ``jaxwind COMMAND ...`` line in a bash block of the README or a docs page names a command
    that exists and only options of it."""
    parser = _parser_options()
    seen = 0
    for page in _pages():
        for block in _blocks(page.read_text(), "bash"):
            for line in block.splitlines():
                for part in re.split(r"&&|;|\|", line.split("#")[0]):
                    words = part.split()
                    if len(words) < 2 or words[0] != "jaxwind":
                        continue
                    command = words[1]
                    if command.startswith("-"):
                        assert command in ("--version", "--help", "-h"), (page, line)
                        continue
                    assert command in parser, f"{page.name}: unknown command in {line!r}"
                    for w in words[2:]:
                        if w.startswith("-"):
                            flag = w.split("=")[0]
                            assert flag in parser[command], f"{page.name}: jaxwind {command} has no {flag} ({line!r})"
                    seen += 1
    assert seen >= 20


# ------------------------------------------------------------------------------------------------
# the pages' code
# ------------------------------------------------------------------------------------------------
def _jaxwind_names_exist(code: str, where: str):
    tree = ast.parse(code)
    modules = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxwind"):
                    modules[a.asname or a.name.split(".")[0]] = importlib.import_module(a.name)
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxwind"):
            mod = importlib.import_module(node.module)
            for a in node.names:
                obj = getattr(mod, a.name, None)
                if obj is None:
                    obj = importlib.import_module(f"{node.module}.{a.name}")
                if getattr(obj, "__name__", "").startswith("jaxwind"):
                    modules[a.asname or a.name] = obj
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules:
            assert hasattr(modules[node.value.id], node.attr), f"{where}: {node.value.id}.{node.attr} does not exist"


def test_python_blocks_of_the_pages_use_names_that_exist():
    n = 0
    for page in _pages():
        if page.parent.name == "tutorials":
            continue  # the tutorials run whole (above)
        for code in _blocks(page.read_text(), "python"):
            _jaxwind_names_exist(code, page.name)
            n += 1
    assert n >= 5


def test_the_pandas_guide_runs(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    blocks = _blocks((DOCS / "how-to" / "pandas.md").read_text(), "python")
    assert len(blocks) >= 4
    for code in blocks:
        exec(compile(code, "docs/how-to/pandas.md", "exec"), {})  # noqa: S102 - the guide's own examples


def test_the_study_file_shown_is_valid():
    from jaxwind.study import schema

    for page in (DOCS / "how-to" / "study-files.md", ROOT / "README.md"):
        block = _blocks(page.read_text(), "toml")[0]
        s = schema.parse_study(tomllib.loads(block), page.name)
        assert [c.label for c in s.controllers] == ["ibc", "ibc-paper", "adaptive-pid"]


# ------------------------------------------------------------------------------------------------
# the README as a front page
# ------------------------------------------------------------------------------------------------
def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines"
    first = _blocks(text, "bash")[0].splitlines()
    assert first[0].startswith("pip install -e . && jaxwind demo")
    assert first[1].startswith("pip install -e '.[test]' && pytest")
    assert "pip install -e '.[docs]' && mkdocs serve" in text
    assert (ROOT / ".ci" / "run").read_text().rstrip().splitlines()[-1] == "pip install -e '.[test]' && pytest"


def test_readme_links_resolve():
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert len(links) >= 30
    for link in links:
        if re.match(r"^[a-z]+:", link) or link.startswith("#"):
            continue
        path = (ROOT / link.split("#")[0]).resolve()
        assert path.exists(), f"README.md links to {link}, which does not exist"
