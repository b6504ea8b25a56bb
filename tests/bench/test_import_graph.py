"""The shapebench modules import one way: no cycle, at module level or inside functions (issue 14),
and in layers (issues 26, 34): core -> geometry -> {datasets, descriptors, matching} ->
evaluation -> kinds -> run -> reports, with the command-line modules above them all.

The graph is read from the sources with :mod:`ast` (nothing is imported): an edge
``a -> b`` for every ``import b`` / ``from b import x`` in ``a``, wherever it is written
(module level, function bodies, ``if TYPE_CHECKING`` blocks), resolved to the shapebench
module it names (``from shapebench.matching import cmc`` is an edge to
``shapebench.matching.cmc``). A function-local import no longer hides a cycle.
"""

from __future__ import annotations

import ast
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _package_dirs() -> dict[str, Path]:
    """``import name -> folder`` of every package in pyproject's ``packages``: its
    ``[tool.setuptools.package-dir]`` entry, else its parent's folder / its last name."""
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapped = setup["package-dir"]
    dirs: dict[str, Path] = {}
    for package in sorted(setup["packages"], key=lambda name: name.count(".")):
        if package in mapped:
            dirs[package] = ROOT / mapped[package]
        else:
            parent, _, last = package.rpartition(".")
            dirs[package] = dirs[parent] / last
    return dirs


def shapebench_modules() -> dict[str, Path]:
    """Every shapebench module name -> its source file (subpackages each once)."""
    modules: dict[str, Path] = {}
    dirs = _package_dirs()
    for package, folder in sorted(dirs.items(), key=lambda item: item[0].count(".")):
        for path in sorted(folder.glob("*.py")):
            name = package if path.stem == "__init__" else f"{package}.{path.stem}"
            modules.setdefault(name, path)
    return modules


def test_every_folder_with_modules_is_a_listed_package():
    """A folder of modules that pyproject does not list would be left out of the wheel
    (and of this graph)."""
    dirs = set(_package_dirs().values())
    for top in set(_package_dirs().values()):
        for init in top.rglob("__init__.py"):
            if "templates" not in init.parts:
                assert init.parent in dirs, f"{init.parent} is not in pyproject's packages"


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest shapebench module that ``name`` (a dotted import path) starts with."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def import_edges(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The shapebench modules that ``module`` imports anywhere in its source.

    ``import a.b, c`` is an edge to each of ``a.b`` and ``c``; ``from a import b, c`` to
    the submodule ``a.b`` where ``b`` is one (else to ``a``), and likewise for every
    other imported name (``c``): every name counts, not only the first.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.stem == "__init__"
    edges: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            targets = [f"{source}.{alias.name}" for alias in node.names]
        for target in targets:
            if not target.startswith("shapebench"):
                continue
            resolved = _resolve(target, modules)  # a.b if a submodule, else a
            if resolved is not None and resolved != module:
                edges.add(resolved)
    return edges


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = [0]
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(node: str) -> None:
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph.get(node, ())):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                item = stack.pop()
                on_stack.discard(item)
                component.append(item)
                if item == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def import_graph() -> dict[str, set[str]]:
    modules = shapebench_modules()
    return {name: import_edges(name, path, modules) for name, path in modules.items()}


def test_the_graph_reader_sees_function_level_imports_and_cycles(tmp_path):
    """The checker itself: a cycle through a function-local import is found."""
    a = tmp_path / "a.py"
    b = tmp_path / "b.py"
    a.write_text("import shapebench.b\n")
    b.write_text("def f():\n    from shapebench import a\n    return a\n")
    modules = {"shapebench.a": a, "shapebench.b": b}
    graph = {name: import_edges(name, path, modules) for name, path in modules.items()}
    assert graph == {"shapebench.a": {"shapebench.b"}, "shapebench.b": {"shapebench.a"}}
    assert find_cycles(graph) == [["shapebench.a", "shapebench.b"]]
    assert find_cycles({"shapebench.a": {"shapebench.b"}, "shapebench.b": set()}) == []


def test_every_name_of_a_from_import_is_an_edge(tmp_path):
    """The checker itself: a cycle through the second name of ``from X import a, b``."""
    files = {"shapebench.pkg": tmp_path / "pkg" / "__init__.py",
             "shapebench.pkg.a": tmp_path / "pkg" / "a.py",
             "shapebench.pkg.b": tmp_path / "pkg" / "b.py",
             "shapebench.pkg.c": tmp_path / "pkg" / "c.py"}
    files["shapebench.pkg"].parent.mkdir()
    files["shapebench.pkg"].write_text("")
    files["shapebench.pkg.a"].write_text("from shapebench.pkg import c, b\n")
    files["shapebench.pkg.b"].write_text("from shapebench.pkg.c import f, g\n")
    files["shapebench.pkg.c"].write_text("def f():\n    from .a import x, y\n")
    graph = {name: import_edges(name, path, files) for name, path in files.items()}
    assert graph["shapebench.pkg.a"] == {"shapebench.pkg.b", "shapebench.pkg.c"}
    assert graph["shapebench.pkg.b"] == {"shapebench.pkg.c"}
    assert graph["shapebench.pkg.c"] == {"shapebench.pkg.a"}
    assert find_cycles(graph) == [["shapebench.pkg.a", "shapebench.pkg.b", "shapebench.pkg.c"]]


# -- layers ----------------------------------------------------------------------------
#: Bottom to top (ARCHITECTURE.md): a module may import its own layer and those below it.
#: ``shapebench``'s own modules live in one folder per layer of ``bench/``; the command-line
#: shell (``shapebench.cli`` and the components' ``cli`` modules) sits above them all.
LAYERS = {
    "core": ["shapebench.core", "shapebench._version"],  # standard library only
    "geometry": ["shapebench.geometry"],
    "components": ["shapebench.datasets", "shapebench.descriptors", "shapebench.matching"],
    "evaluation": ["shapebench.evaluation"],
    "kinds": ["shapebench.kinds"],
    "run": ["shapebench.run"],
    "reports": ["shapebench.reports"],
}
LAYER_NAMES = list(LAYERS)


def layer_of(module: str) -> int:
    """The index in :data:`LAYER_NAMES` of a module (the package root ``shapebench``, its
    ``__init__``, imports only the version: layer 0)."""
    if module == "shapebench":
        return 0
    for index, prefixes in enumerate(LAYERS.values()):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return index
    raise AssertionError(f"{module} is in no layer: put it in one of bench/'s layer folders "
                         f"({', '.join(LAYER_NAMES)}) or the shell (bench/cli/)")


def is_shell(module: str) -> bool:
    """Command-line modules: the application shell, above every layer (they may import
    anything; only the shell imports them)."""
    return (module in ("shapebench.cli", "shapebench.__main__")
            or module.startswith("shapebench.cli.") or module.rsplit(".", 1)[-1] == "cli")


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            if is_shell(target) and not is_shell(module):
                out.append(f"{module} -> {target} (a command-line module)")
            elif not is_shell(module) and layer_of(target) > layer_of(module):
                out.append(f"{module} ({LAYER_NAMES[layer_of(module)]}) -> {target} "
                           f"({LAYER_NAMES[layer_of(target)]})")
    return out


def test_the_layering_checker_finds_an_upward_import():
    graph = {"shapebench.geometry.shape": {"shapebench.run.runner"},
             "shapebench.run.runner": {"shapebench.geometry.shape", "shapebench.core.plugins"},
             "shapebench.core.plugins": {"shapebench.descriptors.base"},
             "shapebench.descriptors.cli": {"shapebench.run.runner"},
             "shapebench.evaluation.cell": {"shapebench.kinds.table"},
             "shapebench.run.plan": {"shapebench.descriptors.cli", "shapebench.evaluation.cell"}}
    assert layer_violations(graph) == [
        "shapebench.core.plugins (core) -> shapebench.descriptors.base (components)",
        "shapebench.evaluation.cell (evaluation) -> shapebench.kinds.table (kinds)",
        "shapebench.geometry.shape (geometry) -> shapebench.run.runner (run)",
        "shapebench.run.plan -> shapebench.descriptors.cli (a command-line module)"]


def test_a_module_outside_the_layer_folders_is_refused():
    import pytest

    with pytest.raises(AssertionError, match="in no layer"):
        layer_of("shapebench.runner")


def test_bench_has_only_layer_folders_and_the_package_files():
    """``bench/`` holds the package's ``__init__``, ``__main__`` and ``_version`` and one
    folder per layer, nothing else: a new module goes into the folder of its layer."""
    bench = ROOT / "bench"
    loose = sorted(p.name for p in bench.glob("*.py"))
    assert loose == ["__init__.py", "__main__.py", "_version.py"]
    folders = {p.name for p in bench.iterdir() if (p / "__init__.py").is_file()}
    assert folders == {"core", "evaluation", "kinds", "run", "cli"}
    named_protocol = [p for p in bench.rglob("*.py") if "protocol" in p.stem]
    assert len(named_protocol) <= 1, named_protocol


def test_layers_core_geometry_components_evaluation_kinds_run_reports():
    """core -> geometry -> {datasets, descriptors, matching} -> evaluation -> kinds -> run
    -> reports, the command-line shell above them all (ARCHITECTURE.md)."""
    graph = import_graph()
    for module in graph:
        if not is_shell(module):
            layer_of(module)  # every module is in a layer
    for module in graph:
        if not is_shell(module) and layer_of(module) == 0:
            outside = {t for t in graph[module] if layer_of(t) != 0}
            assert not outside, f"{module} imports {outside}"
    assert layer_violations(graph) == []


def test_the_bench_pipeline_is_one_way():
    """runner -> plan -> worker -> the two stages -> cell -> pair: no module imports one
    above it."""
    graph = import_graph()
    order = ["shapebench.run.runner", "shapebench.run.plan", "shapebench.run.worker",
             "shapebench.evaluation.stages", "shapebench.evaluation.cell",
             "shapebench.evaluation.pair"]
    assert set(order) <= set(graph)
    for i, module in enumerate(order):
        above = set(order[:i])
        assert not graph[module] & above, f"{module} imports {graph[module] & above}"
    assert "shapebench.run.worker" not in graph["shapebench.run.plan"]


def test_no_import_cycle_among_shapebench_modules():
    graph = import_graph()
    assert len(graph) > 50  # the whole package was read
    cycles = find_cycles(graph)
    assert cycles == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)
