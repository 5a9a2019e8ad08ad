"""The ``test`` extra installs every package the tests import (none is skipped for want of it)."""

from __future__ import annotations

import ast
import re
import sys
from importlib import metadata
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def _name(requirement: str) -> str:
    return re.split(r"[\[<>=!~; ]", requirement.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _extras(requirement: str) -> set:
    m = re.search(r"\[([^\]]*)\]", requirement.split(";")[0])
    return {e.strip() for e in m.group(1).split(",")} if m else set()


def _closure(requirements) -> set:
    """The distributions the requirements install: themselves and, where installed, their own
    requirements (those of the requested extras included), transitively."""
    seen, todo = set(), [(r, _extras(r)) for r in requirements]
    while todo:
        req, extras = todo.pop()
        name = _name(req)
        if name in seen:
            continue
        seen.add(name)
        try:
            deps = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        for dep in deps:
            marker = dep.split(";", 1)[1] if ";" in dep else ""
            wanted = re.findall(r"extra\s*==\s*['\"]([^'\"]+)['\"]", marker)
            if wanted and not set(wanted) & extras:
                continue
            todo.append((dep.split(";")[0], _extras(dep)))
    return seen


def _is_local(module: str) -> bool:
    """A module of this repository (a test helper, a study script, an example), not a package."""
    return module == "jaxwind" or any(next(ROOT.glob(f"{d}/**/{module}.py"), None) is not None
                                      for d in ("tests", "studies", "examples"))


def _third_party_imports() -> set:
    names = set()
    for path in (ROOT / "tests").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module.split(".")[0])
            elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "importorskip"
                  and node.args and isinstance(node.args[0], ast.Constant)):
                names.add(node.args[0].value.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and not _is_local(n)}


def test_the_test_extra_installs_every_package_the_tests_import():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    provided = _closure(project["dependencies"] + project["optional-dependencies"]["test"])
    dists = metadata.packages_distributions()
    imports = _third_party_imports()
    assert "optuna" in imports  # the Optuna TPE test
    missing = []
    for module in sorted(imports):
        names = {d.lower().replace("_", "-") for d in dists.get(module, [module])}
        if not names & provided:
            missing.append(f"{module} ({', '.join(sorted(names))})")
    assert not missing, f"the test extra does not install {missing}"
