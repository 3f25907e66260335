"""Package structure, read from the source with `ast` (nothing is imported): no import cycle
between modules, the SITL stub stands alone, core/ is pure, and private names stay private.

Every import counts: module level, inside functions and under TYPE_CHECKING; relative imports
are resolved against the importing module's package.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs_planner", "sitl_stub")

CORE = "gcs_planner.core"
CORE_FORBIDDEN = ("pydantic", "yaml", "asyncio", "pymavlink", "mavsdk", "aiomqtt",
                  "gcs_planner.mission", "gcs_planner.link")
# Calls that read or write files: core/ gets arrays and settings, never paths.
FILE_IO_CALLS = {"open", "imread", "imwrite", "read_text", "read_bytes", "write_text",
                 "write_bytes", "loadtxt", "savetxt", "fromfile", "tofile"}


@dataclass(frozen=True)
class Import:
    importer: str
    target: str
    """The module imported: a known module of PACKAGES when it is one, else the dotted name."""
    names: tuple[str, ...]
    """Names taken with `from target import ...` (empty when a module itself is imported)."""
    bound: str | None
    """The importer's name for the module when one of ours is bound (`from . import x`)."""
    line: int


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def sources() -> dict[str, Path]:
    return {module_name(p): p
            for package in PACKAGES for p in sorted((REPO / package).rglob("*.py"))}


@cache
def tree_of(module: str) -> ast.Module:
    path = sources()[module]
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def known(name: str) -> str:
    """The longest prefix of a dotted name that is one of our modules (the name itself if none)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in sources():
            return ".".join(parts[:end])
    return name


def imports_in(module: str, tree: ast.Module, is_package: bool) -> list[Import]:
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                bound = a.asname or a.name.partition(".")[0]
                ours = known(a.name) in sources()
                found.append(Import(module, known(a.name), (), bound if ours else None,
                                    node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                source = f"{base}.{node.module}" if node.module else base
            else:
                source = node.module or ""
            for a in node.names:
                submodule = f"{source}.{a.name}"
                if submodule in sources():  # `from . import x` with x a module
                    found.append(Import(module, submodule, (), a.asname or a.name, node.lineno))
                else:
                    found.append(Import(module, known(source), (a.name,), None, node.lineno))
    return found


def imports_of(module: str) -> list[Import]:
    return imports_in(module, tree_of(module), sources()[module].name == "__init__.py")


def private_attributes_of_modules(module: str, tree: ast.Module,
                                  imports: list[Import]) -> list[str]:
    """`x._name` in `module` where `x` is one of our modules it imported."""
    modules = {i.bound for i in imports if i.bound}
    return [f"{module}:{node.lineno}: {node.value.id}.{node.attr}"
            for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in modules and is_private(node.attr)]


def is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


@cache
def all_imports() -> tuple[Import, ...]:
    return tuple(i for module in sources() for i in imports_of(module))


def is_under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def where(i: Import) -> str:
    """file:line: target, for failure messages."""
    return f"{sources()[i.importer].relative_to(REPO)}:{i.line}: {i.target}"


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as [a, b, ..., a], or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    for root in sorted(graph):
        if root in state:
            continue
        path, stack = [root], [iter(sorted(graph[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif nxt not in state:
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def import_graph(node_of: Callable[[str], str]) -> dict[str, set[str]]:
    """Who imports whom among our modules, each module counted as `node_of(module)`."""
    graph: dict[str, set[str]] = {node_of(m): set() for m in sources()}
    for i in all_imports():
        if i.target in sources():
            a, b = node_of(i.importer), node_of(i.target)
            if a != b:
                graph[a].add(b)
    return graph


def package_of(module: str) -> str:
    """A first-level subpackage (gcs_planner.link) or a first-level module (gcs_planner.agent)."""
    return ".".join(module.split(".")[:2])


def test_the_graph_sees_every_kind_of_import_and_private_module_attributes() -> None:
    edges = {(i.importer, i.target) for i in all_imports()}
    assert ("gcs_planner.plan.world", "gcs_planner.core.heightmap") in edges  # from .core.heightmap
    assert ("gcs_planner.commands.plan", "gcs_planner.plan.pipeline") in edges  # inside run()
    assert ("gcs_planner.link.connection", "gcs_planner.mission.model") in edges  # TYPE_CHECKING
    assert ("gcs_planner.commands.check", "gcs_planner.commands") in edges  # from . import name
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None
    snippet = ast.parse("from . import report\nfrom .core import geometry as g\n"
                        "from .errors import _hidden\ndef f():\n    g._kernel(report._x, y._z)")
    imports = imports_in("gcs_planner.world", snippet, is_package=False)
    assert [(i.target, i.names, i.bound) for i in imports] == [
        ("gcs_planner.report", (), "report"), ("gcs_planner.core.geometry", (), "g"),
        ("gcs_planner.errors", ("_hidden",), None)]
    found = private_attributes_of_modules("gcs_planner.world", snippet, imports)
    assert [use.rsplit(" ", 1)[1] for use in found] == ["g._kernel", "report._x"]


def test_no_import_cycle_between_modules() -> None:
    cycle = find_cycle(import_graph(lambda module: module))
    assert cycle is None, " -> ".join(cycle)


def test_no_import_cycle_between_packages() -> None:
    cycle = find_cycle(import_graph(package_of))
    assert cycle is None, " -> ".join(cycle)


def test_sitl_stub_never_imports_gcs_planner() -> None:
    bad = sorted({where(i) for i in all_imports()
                  if is_under(i.importer, "sitl_stub") and is_under(i.target, "gcs_planner")})
    assert not bad, bad


def test_core_imports_no_settings_model_io_or_network_package() -> None:
    bad = sorted({where(i) for i in all_imports() if is_under(i.importer, CORE)
                  and any(is_under(i.target, forbidden) for forbidden in CORE_FORBIDDEN)})
    assert not bad, bad


def test_core_does_no_file_io() -> None:
    bad = []
    for module in sources():
        if not is_under(module, CORE):
            continue
        for node in ast.walk(tree_of(module)):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
                if name in FILE_IO_CALLS:
                    bad.append(f"{module}:{node.lineno}: {name}()")
    assert not bad, bad


def test_no_module_imports_a_private_name_from_another() -> None:
    bad = [f"{where(i)} import {name}" for i in all_imports() for name in i.names
           if is_private(name)]
    for module in sources():
        imports = list(imports_of(module))
        bad += private_attributes_of_modules(module, tree_of(module), imports)
    assert not bad, bad
