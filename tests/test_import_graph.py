"""The import graph of the jaxwind package has no cycles: no module imports one that imports it
back, also through imports inside functions (a lazy import only hides a circle until someone calls
the function in a new order).

Edges are read from the source with ``ast`` (every ``import``/``from ... import`` anywhere in a module,
at module level or inside a function or class): ``from pkg import name`` is an edge to ``pkg.name``
where that is a module, else to ``pkg`` (``from . import __version__`` needs the package itself). The
implicit import of a module's parent package (Python runs ``jaxwind/__init__.py`` before any
``jaxwind.x``) is not an edge: every package would otherwise be in a cycle with its own submodules.
Nothing is excluded.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "jaxwind"


def modules(root: Path = ROOT) -> dict:
    """``{dotted module name: (path, is_package)}`` of every ``.py`` file of the package."""
    out = {}
    for p in sorted(root.rglob("*.py")):
        parts = list(p.relative_to(root.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return out


def _absolute(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(mods: dict, package: str = "jaxwind") -> dict:
    """``{module: {imported jaxwind module: first line}}`` over every import statement in each module."""
    graph = {}
    for name, (path, is_pkg) in mods.items():
        edges = {}
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(name, is_pkg, node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                if t == package or t.startswith(package + "."):
                    while t not in mods:  # `import jaxwind.x.y` of a name inside a module
                        t = t.rsplit(".", 1)[0]
                    edges.setdefault(t, node.lineno)
        graph[name] = edges
    return graph


def cycles(graph: dict) -> list:
    """The strongly connected components of more than one module, and the modules importing themselves
    (Tarjan's algorithm, iterative)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1 or v in graph[v]:
                    out.append(sorted(comp))
    return out


def describe(graph: dict, comp: list) -> str:
    return "; ".join(f"{a} (line {line}) -> {b}" for a in comp for b, line in sorted(graph[a].items()) if b in comp)


def test_the_parser_sees_imports_inside_functions_and_relative_ones(tmp_path):
    """The graph reader on a made-up package: a lazy import inside a function closes a cycle, a
    package's ``from . import x`` is an edge to the submodule, ``from . import name`` to the package."""
    pkg = tmp_path / "jaxwind"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from . import a\n")
    (pkg / "a.py").write_text("import numpy\nfrom .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..a import thing\n    return thing\n")
    (pkg / "c.py").write_text("from . import __version__\nimport jaxwind.sub.b\n")
    mods = modules(pkg)
    g = import_graph(mods)
    assert g["jaxwind"] == {"jaxwind.a": 1}
    assert g["jaxwind.a"] == {"jaxwind.sub.b": 2}
    assert g["jaxwind.sub.b"] == {"jaxwind.a": 2}
    assert g["jaxwind.c"] == {"jaxwind": 1, "jaxwind.sub.b": 2}
    assert cycles(g) == [["jaxwind.a", "jaxwind.sub.b"]]
    (pkg / "sub" / "b.py").write_text("def f():\n    from jaxwind.sub import b\n")  # a module importing itself
    assert cycles(import_graph(modules(pkg))) == [["jaxwind.sub.b"]]


def test_the_jaxwind_import_graph_has_no_cycles():
    mods = modules()
    assert {"jaxwind", "jaxwind.study", "jaxwind.study.schema", "jaxwind.tuning", "jaxwind.wind",
            "jaxwind.openfast"} <= set(mods)
    g = import_graph(mods)
    # the edges that used to close the circles of issue 25 still exist one way
    assert "jaxwind.study.schema" in g["jaxwind.tuning"]
    assert "jaxwind.openfast" in g["jaxwind.wind"]
    found = cycles(g)
    assert not found, "import cycles: " + " | ".join(describe(g, c) for c in found)


@pytest.mark.parametrize("name", ["jaxwind.tuning.TuneSpec", "jaxwind.study.schema.TuneSpec",
                                  "jaxwind.wind.turbsim_wind", "jaxwind.wind.load_wind_folder",
                                  "jaxwind.study.scenario.sim_config", "jaxwind.study.sim_config"])
def test_moved_names_stay_importable(name):
    import importlib

    module, attr = name.rsplit(".", 1)
    assert callable(getattr(importlib.import_module(module), attr))
