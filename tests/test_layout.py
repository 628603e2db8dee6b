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
