"""The package's modules import one another in one direction: no import cycle, counting the
imports inside functions (a cycle hidden there still ties the modules together)."""

import ast
from pathlib import Path

import wint3r_export

PACKAGE = Path(wint3r_export.__file__).parent

# The int8 modules, each importing only those after it.
INT8_LAYERS = ("quant_study", "quantize", "conv_static", "quant_common")


def imports(package: Path) -> dict[str, set[str]]:
    """Every module of `package` (dotted names) → the modules of `package` it imports anywhere in
    its text, at the top or inside a function."""
    root = package.name
    modules = {}
    for path in package.rglob("*.py"):
        parts = path.relative_to(package.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    edges = {}
    for name, path in modules.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join([*here[: len(here) - node.level + 1], *filter(None, [node.module])])
                found |= {base, *(f"{base}.{a.name}" for a in node.names)}
        edges[name] = {m for m in found if m in modules and m != name and m.split(".")[0] == root}
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of `edges`: its strongly connected components of more than one module."""
    index, low, stack, out = {}, {}, [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = stack[stack.index(v) :]
            del stack[stack.index(v) :]
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_no_module_of_the_package_imports_itself_back():
    edges = imports(PACKAGE)
    assert "wint3r_export.quantize" in edges and "wint3r_export.model.wint3r" in edges
    assert cycles(edges) == []


def test_the_int8_modules_import_downwards_only():
    edges = imports(PACKAGE)
    for i, name in enumerate(INT8_LAYERS):
        above = {f"wint3r_export.{m}" for m in INT8_LAYERS[: i + 1]}
        assert not edges[f"wint3r_export.{name}"] & above, name
    assert "wint3r_export.quant_common" in edges["wint3r_export.conv_static"]


def test_a_cycle_through_a_function_local_import_is_found(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import f\n")
    (pkg / "b.py").write_text("def f():\n    from .sub import c\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("def g():\n    from .. import a\n")
    (pkg / "d.py").write_text("import pkg.a\n")
    edges = imports(pkg)
    assert edges["pkg.d"] == {"pkg.a"}
    assert cycles(edges) == [["pkg.a", "pkg.b", "pkg.sub.c"]]
