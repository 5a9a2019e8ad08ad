"""The ``test`` extra installs every package the tests import (none is skipped for want of it)."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
# an import name -> the distribution that provides it, where the two differ
_DIST = {"openfast_io": "openfast-io", "distributed": "dask", "tomli": "tomli"}


def _requirement_names(reqs):
    return {re.split(r"[\[<>=!~; ]", r, maxsplit=1)[0].lower() for r in reqs}


def _third_party_imports():
    names = set()
    local = {p.stem for p in (ROOT / "tests").glob("*.py")} | {"jaxwind", "conftest"}
    for path in (ROOT / "tests").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module.split(".")[0])
            elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "importorskip"
                  and node.args and isinstance(node.args[0], ast.Constant)):
                names.add(node.args[0].value.split(".")[0])
    return {n for n in names if n not in local and n not in sys.stdlib_module_names}


def test_the_test_extra_installs_every_package_the_tests_import():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    provided = _requirement_names(project["dependencies"]) | _requirement_names(
        project["optional-dependencies"]["test"])
    needed = {_DIST.get(n, n).lower() for n in _third_party_imports()}
    assert "optuna" in needed  # the Optuna TPE test
    assert needed <= provided, f"the test extra lacks {sorted(needed - provided)}"
