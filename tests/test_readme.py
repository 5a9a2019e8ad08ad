"""The generated blocks of the README and of the docs pages match the studies' stored results and the
code they are generated from (studies/readme.py --check)."""

from __future__ import annotations

import importlib.util
import json
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _readme_module():
    spec = importlib.util.spec_from_file_location("_studies_readme", ROOT / "studies" / "readme.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["_studies_readme"] = module
    spec.loader.exec_module(module)
    return module


readme = _readme_module()


def test_readme_generated_blocks_are_current():
    problems = readme.check_all(ROOT)
    assert not problems, "\n\n".join(problems)


def test_readme_has_generated_blocks():
    for page in readme.pages(ROOT):
        blocks = readme.find_blocks(page.read_text().splitlines(keepends=True))
        assert len({b.script for b in blocks}) == len(blocks), f"a study's block appears twice in {page}"
    assert readme.find_blocks((ROOT / "README.md").read_text().splitlines(keepends=True))


def test_every_study_with_stored_results_has_its_block_on_a_page():
    """Every study script with a readme_section and stored results is shown somewhere: in the README
    or on a docs page (the results moved from the README to the site, none was dropped)."""
    shown = {b.script for page in readme.pages(ROOT)
             for b in readme.find_blocks(page.read_text().splitlines(keepends=True))}
    studies = {f"studies/{p.name}" for p in (ROOT / "studies").glob("*.py")
               if "def readme_section" in p.read_text() and (ROOT / "studies" / "results" / p.stem).is_dir()}
    assert studies <= shown, sorted(studies - shown)


def test_a_docs_page_block_links_from_its_place(tmp_path):
    """On a docs page a block's repository links point from the page (docs/X is X in the site)."""
    text = "[a](studies/results/toy/summary.md), ![f](studies/results/toy/f.png), [m](docs/MODEL.md), [w](https://x.org/a)"
    page = tmp_path / "docs" / "results" / "toy.md"
    out = readme.relink(text, page, tmp_path)
    assert out == ("[a](../studies/results/toy/summary.md), ![f](../studies/results/toy/f.png), [m](../MODEL.md), "
                   "[w](https://x.org/a)")
    assert readme.relink(text, tmp_path / "README.md", tmp_path) == text


STUDY = textwrap.dedent('''
    import json
    from pathlib import Path

    def readme_section(results_dir: Path) -> str:
        m = json.loads((Path(results_dir) / "metrics.json").read_text())
        return f"The toy study measured C1 = {m['C1']:.3g}."
''')


def _toy(tmp_path: Path, c1: float, body: str | None = None) -> Path:
    (tmp_path / "studies" / "results" / "toy").mkdir(parents=True, exist_ok=True)
    (tmp_path / "studies" / "toy.py").write_text(STUDY)
    (tmp_path / "studies" / "results" / "toy" / "metrics.json").write_text(json.dumps({"C1": c1}))
    text = body if body is not None else "The toy study measured C1 = 0.00123.\n"
    readme_path = tmp_path / "README.md"
    readme_path.write_text("# toy\n\nbefore\n<!-- BEGIN generated: studies/toy.py -->\n" + text
                           + "<!-- END generated: studies/toy.py -->\nafter\n")
    return readme_path


def test_current_block_passes(tmp_path):
    path = _toy(tmp_path, 0.00123)
    assert readme.check(path, tmp_path) == []
    assert readme.main(["--check", "--readme", str(path), "--root", str(tmp_path)]) == 0


def test_changed_number_is_caught_and_rewritten(tmp_path, capsys):
    path = _toy(tmp_path, 0.00124)  # the stored result changed; the README still says 0.00123
    problems = readme.check(path, tmp_path)
    assert len(problems) == 1 and "stale block: studies/toy.py" in problems[0]
    assert "-The toy study measured C1 = 0.00123." in problems[0]
    assert "+The toy study measured C1 = 0.00124." in problems[0]
    assert readme.main(["--check", "--readme", str(path), "--root", str(tmp_path)]) == 1
    assert "studies/toy.py" in capsys.readouterr().err
    # rewriting fixes it and leaves the text outside the block alone
    assert readme.main(["--readme", str(path), "--root", str(tmp_path)]) == 0
    text = path.read_text()
    assert "C1 = 0.00124." in text and "0.00123" not in text
    assert text.startswith("# toy\n\nbefore\n") and text.endswith("-->\nafter\n")
    assert readme.check(path, tmp_path) == []


def test_missing_stored_file_fails(tmp_path):
    path = _toy(tmp_path, 0.00123)
    (tmp_path / "studies" / "results" / "toy" / "metrics.json").unlink()
    problems = readme.check(path, tmp_path)
    assert len(problems) == 1 and "studies/toy.py" in problems[0] and "missing" in problems[0]


def test_missing_results_folder_or_function_fails(tmp_path):
    path = _toy(tmp_path, 0.00123)
    (tmp_path / "studies" / "results" / "toy" / "metrics.json").unlink()
    (tmp_path / "studies" / "results" / "toy").rmdir()
    assert "are missing" in readme.check(path, tmp_path)[0]
    (tmp_path / "studies" / "toy.py").write_text("X = 1\n")
    assert "defines no readme_section" in readme.check(path, tmp_path)[0]
    (tmp_path / "studies" / "toy.py").unlink()
    assert "does not exist" in readme.check(path, tmp_path)[0]


def test_unclosed_block_fails(tmp_path):
    path = tmp_path / "README.md"
    path.write_text("<!-- BEGIN generated: studies/toy.py -->\ntext\n")
    problems = readme.check(path, tmp_path)
    assert len(problems) == 1 and "no '<!-- END generated: studies/toy.py -->'" in problems[0]
    with pytest.raises(readme.ReadmeError):
        readme.find_blocks(["<!-- END generated: studies/toy.py -->\n"])


def _python_blocks(text):
    import re

    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_blocks_use_names_that_exist():
    """Every README Python block parses, its jaxwind imports resolve and every attribute it uses of an
    imported jaxwind module exists (third-party modules: only when installed)."""
    import ast
    import importlib
    import importlib.util

    blocks = _python_blocks((ROOT / "README.md").read_text())
    assert blocks
    for code in blocks:
        tree = ast.parse(code)
        modules = {}  # local name -> module object
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if importlib.util.find_spec(a.name.split(".")[0]) is None:
                        assert not a.name.startswith("jaxwind"), a.name
                        continue
                    modules[a.asname or a.name.split(".")[0]] = importlib.import_module(a.name)
            elif isinstance(node, ast.ImportFrom):
                if importlib.util.find_spec(node.module.split(".")[0]) is None:
                    assert not node.module.startswith("jaxwind"), node.module
                    continue
                mod = importlib.import_module(node.module)
                for a in node.names:
                    try:
                        obj = getattr(mod, a.name)
                    except AttributeError:
                        obj = importlib.import_module(f"{node.module}.{a.name}")  # a submodule
                    if hasattr(obj, "__name__") and getattr(obj, "__name__", "").startswith("jaxwind"):
                        modules[a.asname or a.name] = obj
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules:
                mod = modules[node.value.id]
                if getattr(mod, "__name__", "").startswith("jaxwind"):
                    assert hasattr(mod, node.attr), f"README uses {node.value.id}.{node.attr}: {mod.__name__} has none"


def test_docs_generators_ignore_what_this_process_registered(monkeypatch):
    """The schema page lists jaxwind's own kinds: a controller a test (or a plugin) registered in this
    process does not make its block stale."""
    import jaxwind as jw
    from jaxwind import registry

    monkeypatch.setattr(registry, "_CONTROLLERS", dict(registry._CONTROLLERS))  # undone after the test

    @jw.pytree_dataclass
    class _Probe:
        kp: float = 1.0

    jw.register_controller("probe-for-the-docs-check", _Probe)
    assert "probe-for-the-docs-check" in jw.controller_kinds()
    page = ROOT / "docs" / "how-to" / "study-files.md"
    assert readme.check(page, ROOT) == []
