"""The README's layout block names every module and subpackage, so the map cannot drift from the code."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_layout_lists_every_module():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Layout", 1)[1].split("```")[1]
    named = set(re.findall(r"[\w]+\.py", block)) | set(re.findall(r"(\w+)/", block))
    package = ROOT / "planner"
    modules = {p.name for p in package.rglob("*.py") if p.name != "__init__.py"}
    subpackages = {p.parent.name for p in package.rglob("__init__.py") if p.parent != package}
    assert modules - named == set(), f"modules missing from the README layout: {sorted(modules - named)}"
    assert subpackages - named == set(), f"subpackages missing from the README layout: {sorted(subpackages - named)}"


# lowest first: a module may import from its own layer and the layers below it, never from one above
LAYERS = (
    {"errors", "validate", "resources", "cache", "files", "scratch", "parallel"},  # the core: only each other
    {"robot"},  # the Pinocchio model, kinematics, exact geometry
    {"world"},  # obstacles, scenes, MotionBenchMaker, clouds, cameras
    {"learned"},  # link networks, self-collision SVM, CasADi twin, training
    {"planning"},  # seeds, trajectory optimisation, verification, IK, results, solve
    {"reactive"},  # NEO and NEO-SS
    {"bench"},  # benchmarks
    {"tools"},  # command line, viewer, rendering
)
FACADE = {"__init__", "__main__"}  # planner/__init__.py and __main__.py gather the public names from every layer


def _layer(top: str) -> int:
    return next(i for i, names in enumerate(LAYERS) if top in names)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute planner module) of every import in the file, function-level ones included."""
    import ast

    package = list(path.relative_to(ROOT).with_suffix("").parts[:-1])  # e.g. ["planner", "world"]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            names = [module + "." + a.name for a in node.names] if not node.module else [module]
            found += [(node.lineno, m) for m in names if m.startswith("planner.")]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("planner.")]
    return found


def test_every_module_sits_in_a_layer():
    tops = {p.stem if p.suffix else p.name for p in (ROOT / "planner").iterdir() if p.suffix == ".py" or p.is_dir()}
    tops -= FACADE | {"__pycache__"}
    unplaced = sorted(t for t in tops if not any(t in names for names in LAYERS))
    assert not unplaced, f"modules or subpackages in no layer of tests/test_layout.py: {unplaced}"


def test_imports_go_down_the_layers_only():
    bad = []
    for path in sorted((ROOT / "planner").rglob("*.py")):
        rel = path.relative_to(ROOT / "planner")
        if len(rel.parts) == 1 and rel.stem in FACADE:
            continue
        here = _layer(rel.parts[0] if len(rel.parts) > 1 else rel.stem)
        for line, module in _imports(path):
            top = module.split(".")[1]
            if top in FACADE or _layer(top) > here:
                bad.append(f"{rel}:{line} imports {module}")
    assert not bad, "imports from a higher layer (or the package facade):\n" + "\n".join(bad)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """planner module -> the planner modules it imports (every import: module-level, in functions, TYPE_CHECKING)."""
    files = {_module_name(p): p for p in (ROOT / "planner").rglob("*.py")}

    def resolve(name: str) -> str:  # "planner.robot.arm.Robot" -> "planner.robot.arm"
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name

    return {m: {resolve(t) for _, t in _imports(p)} - {m, ""} for m, p in files.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


# cycles known outside the robot layer, to be removed (issue 34, item 4); a new one fails the test
KNOWN_CYCLES = (
    ["planner.planning.cartesian", "planner.planning.solver"],
    ["planner.bench.cloud", "planner.bench.generate", "planner.bench.manipulation"],
)


def test_no_import_cycles():
    cycles = _cycles(_import_graph())
    new = [c for c in cycles if c not in KNOWN_CYCLES]
    assert not new, "modules that import each other (directly or round a loop): " + "; ".join(map(" <-> ".join, new))
    assert not [c for c in cycles if any(m.startswith("planner.robot.") for m in c)]


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]] and _cycles({"a": {"b"}, "b": set()}) == []


# private names imported across modules, to be made public (issue 34, item 4); a new one fails the test
KNOWN_PRIVATE_IMPORTS: set[str] = set()


def _private_imports(path: Path) -> list[str]:
    """'<file> imports <module>.<_name>' for every ``from planner... import _name`` in a planner file."""
    import ast

    rel = path.relative_to(ROOT / "planner")
    package = list(path.relative_to(ROOT).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            if not module.startswith("planner"):
                continue
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append(f"{rel.as_posix()} imports {module}.{alias.name}")
    return found


def test_no_private_names_imported_across_modules():
    found = {f for path in sorted((ROOT / "planner").rglob("*.py")) for f in _private_imports(path)}
    new = sorted(found - KNOWN_PRIVATE_IMPORTS)
    assert not new, "private names imported from another module (make them public):\n" + "\n".join(new)
