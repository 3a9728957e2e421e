"""The report's modules import downwards only: common, schema and flops (nothing of the
package) ← classes ← derived, splice ← tables ← render ← __main__, with the steps beside the
renderer (they measure; they neither render nor splice). Imports inside functions count."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "perf_report"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"


def imports() -> dict[str, set[str]]:
    """Each module of the package and the modules of the package it imports."""
    names = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    out = {}
    for name, path in names.items():
        # The package a relative import starts from: a package's own, or its module's.
        package = path.name == "__init__.py" and name != "__init__"
        here = name.split(".") if package else name.split(".")[:-1]
        got = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = here[: len(here) - (node.level - 1)] if node.level > 1 else here
                target = ".".join([*base, *(node.module or "").split(".")]).strip(".")
                for a in node.names:  # a module of the package, or a name of `target`'s
                    sub = f"{target}.{a.name}".strip(".")
                    got.add(sub if sub in names else target or "__init__")
        out[name] = got - {name}
    return out


def order(graph: dict[str, set[str]]) -> list[str]:
    """The modules, each after everything it imports; an AssertionError names a cycle."""
    done: list[str] = []
    path: list[str] = []

    def visit(m):
        assert m not in path, f"import cycle: {' → '.join(path[path.index(m) :] + [m])}"
        if m in done:
            return
        path.append(m)
        for dep in sorted(graph.get(m, ())):
            visit(dep)
        path.pop()
        done.append(m)

    for m in sorted(graph):
        visit(m)
    return done


def test_no_module_imports_one_that_imports_it():
    graph = imports()
    assert {"tables", "render", "derived", "splice", "steps.env"} <= set(graph)
    order(graph)


def test_each_layer_imports_only_the_ones_below():
    graph = imports()
    below = {
        "common": set(),
        "schema": set(),
        "flops": set(),
        "classes": {"schema"},
        "derived": {"common", "flops"},
        "splice": {"classes"},
        "tables": {"classes", "common", "derived", "flops", "schema"},
        "render": {"classes", "common", "derived", "splice", "tables"},
    }
    for name, allowed in below.items():
        assert graph[name] <= allowed, f"{name} imports {sorted(graph[name] - allowed)}"
    for name, deps in graph.items():
        if name.startswith("steps"):
            assert not deps & {"tables", "render", "splice", "__main__"}, name


def test_a_cycle_is_named():
    try:
        order({"a": {"b"}, "b": {"c"}, "c": {"a"}})
    except AssertionError as e:
        assert "import cycle: a → b → c → a" in str(e)
    else:
        raise AssertionError("the cycle was not found")
