"""The import rules of CONTRIBUTING.md, read from the source (nothing is imported to check them).

- ``stereo_edu.ref`` and the checks never import torch or anything above them;
- a name with a leading underscore is used only by the module that defines it, and a private
  module (``ref/_compiled/``) only by the package that holds it;
- the modules of the library import one another without a cycle;
- a test module imports shared helpers from ``tests/helpers.py``, never from another test module.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "stereo_edu"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def package_of(path: Path) -> str:
    """The package a module belongs to: itself for an ``__init__``, else its folder."""
    name = module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def absolute(node: ast.ImportFrom, path: Path) -> str:
    """The module an ``from X import ...`` reads from, relative imports resolved."""
    if not node.level:
        return node.module or ""
    base = package_of(path).split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(path: Path):
    """Each import of a file as (line, module, name or None): ``from m import n`` gives (m, n),
    ``import m`` gives (m, None); function-level imports included."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, None
        elif isinstance(node, ast.ImportFrom):
            for a in node.names:
                yield node.lineno, absolute(node, path), a.name


def library_files() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def known_modules() -> set[str]:
    return {module_name(p) for p in library_files()}


def targets(path: Path, modules: set[str]):
    """The library modules a file imports, as (line, module, name or None): ``from pkg import mod``
    counts as an import of ``pkg.mod``."""
    for line, module, name in imports(path):
        if name is not None and f"{module}.{name}" in modules:
            yield line, f"{module}.{name}", None
        elif module in modules:
            yield line, module, name


def private_uses(path: Path, modules: set[str], me: str | None = None) -> list[str]:
    """Uses by ``path`` (module ``me``) of another module's private names, and of a private module
    from outside the package that holds it."""
    me = me or module_name(path)
    where = path.name if me.startswith("probe") else path.relative_to(ROOT)
    found = []
    for line, module, name in targets(path, modules):
        if module == me:
            continue
        parts = module.split(".")
        first = next((i for i, part in enumerate(parts) if is_private(part)), None)
        if first is not None and not me.startswith(".".join(parts[:first]) + "."):
            found.append(f"{where}:{line}: private module {module}")
        if name is not None and is_private(name):
            found.append(f"{where}:{line}: {module}.{name}")
    tree = ast.parse(path.read_text(), str(path))
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    aliases[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            base = absolute(node, path)
            for a in node.names:
                if f"{base}.{a.name}" in modules:
                    aliases[a.asname or a.name] = f"{base}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and is_private(node.attr):
            chain, value = [], node.value
            while isinstance(value, ast.Attribute):
                chain.append(value.attr)
                value = value.value
            if isinstance(value, ast.Name) and value.id in aliases:
                owner = ".".join([aliases[value.id]] + chain[::-1])
                if owner != me and owner in modules:
                    found.append(f"{where}:{node.lineno}: {owner}.{node.attr}")
    return found


def test_no_module_uses_another_modules_private_names():
    modules = known_modules()
    files = library_files() + sorted((ROOT / "bench").glob("*.py"))
    found = [use for p in files for use in private_uses(p, modules)]
    assert not found, "private names used outside their module:\n" + "\n".join(found)


def graph() -> dict[str, set[str]]:
    modules = known_modules()
    edges = {m: set() for m in modules}
    for p in library_files():
        me = module_name(p)
        for _, module, _ in targets(p, modules):
            # A package's __init__ imported for one of its modules is not an edge back to the package.
            if module != me and not me.startswith(module + "."):
                edges[me].add(module)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_library_has_no_import_cycle():
    assert cycles(graph()) == []


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_references_never_reach_torch_or_the_layers_above():
    allowed = ("stereo_edu.ref", "stereo_edu.checks")
    found = []
    for p in library_files():
        me = module_name(p)
        if not me.startswith(allowed):
            continue
        for line, module, _ in imports(p):
            above = module.startswith("stereo_edu.") and not module.startswith(allowed)
            if module.split(".")[0] == "torch" or above:
                found.append(f"{p.relative_to(ROOT)}:{line}: {module}")
    assert not found, "ref/ imports torch or a layer above it:\n" + "\n".join(found)


def test_compiled_kernels_import_nothing_from_ref():
    found = [f"{p.relative_to(ROOT)}:{line}: {module}"
             for p in sorted((PACKAGE / "ref" / "_compiled").glob("*.py"))
             for line, module, _ in imports(p)
             if module.startswith("stereo_edu") and not module.startswith("stereo_edu.ref._compiled")]
    assert not found, "compiled kernels take arrays and import nothing from ref/:\n" + "\n".join(found)


def test_test_modules_share_helpers_through_helpers_py():
    found = [f"{p.relative_to(ROOT)}:{line}: {module}"
             for p in sorted((ROOT / "tests").glob("test_*.py"))
             for line, module, _ in imports(p) if module.startswith("tests.test_")]
    assert not found, "a test module imports another test module:\n" + "\n".join(found)


def test_private_use_finder_sees_both_forms(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import stereo_edu as se\nfrom stereo_edu.ref import cost as c\n"
                     "from stereo_edu.ref.cost import _a\nc._b(1)\nse.ref._compiled\nc.ad(1)\n")
    found = sorted(f.split(": ")[1] for f in private_uses(probe, known_modules(), me="probe"))
    assert found == ["stereo_edu.ref._compiled", "stereo_edu.ref.cost._a", "stereo_edu.ref.cost._b"]
