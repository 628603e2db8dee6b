"""The documentation holds: the API reference names every public name, the README stays short, every page is in the
site's navigation, and the getting-started examples run as written."""

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import planner

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
API = DOCS / "api.md"


def _directive_objects() -> dict[str, object]:
    """Every ``::: dotted.path`` of the API reference, imported: the object each one renders."""
    objects = {}
    for path in re.findall(r"^::: ([\w.]+)\s*$", API.read_text(), flags=re.MULTILINE):
        module, _, attribute = path.rpartition(".")
        try:
            objects[path] = getattr(importlib.import_module(module), attribute)
        except (ImportError, AttributeError):
            objects[path] = importlib.import_module(path)  # a module itself (planner.parallel)
    return objects


def test_api_reference_covers_every_public_name():
    rendered = _directive_objects()
    missing = [name for name in planner.__all__ if not any(obj is getattr(planner, name) for obj in rendered.values())]
    assert not missing, f"docs/api.md has no '::: ...' entry for planner.{missing}; add one per public name"


def test_api_reference_renders_only_public_names():
    public = [getattr(planner, name) for name in planner.__all__]
    extra = [path for path, obj in _directive_objects().items() if not any(obj is p for p in public)]
    assert not extra, f"docs/api.md renders {extra}, which planner.__all__ does not export"


def test_readme_is_short():
    lines = len((ROOT / "README.md").read_text().splitlines())
    assert lines <= 220, f"README.md has {lines} lines (at most 220): move detail into a docs/ page and link it"


def _nav_pages() -> set[str]:
    return set(re.findall(r":\s*([\w./-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), flags=re.MULTILINE))


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    nav = _nav_pages()
    assert not (nav - pages), f"mkdocs.yml's nav names pages that do not exist: {sorted(nav - pages)}"
    assert not (pages - nav), f"pages in docs/ missing from mkdocs.yml's nav: {sorted(pages - nav)}"


def test_readme_links_point_at_files():
    links = re.findall(r"\]\(((?:docs/)[^)#]+)(?:#[^)]*)?\)", (ROOT / "README.md").read_text())
    broken = [link for link in links if not (ROOT / link).exists()]
    assert links and not broken, f"README.md links to missing files: {broken}"


def _python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.MULTILINE | re.DOTALL)


# the pages' Python blocks that run as written (the others show a shape of use with the caller's own data)
RUNNABLE = [
    ("getting-started.md", 0),
    ("getting-started.md", 1),
    ("learned-distance.md", 0),
    ("pose-goals.md", 0),
    ("trajectories.md", 0),
]


@pytest.mark.parametrize(("page", "index"), RUNNABLE)
def test_page_examples_run(page, index, tmp_path):
    """The block runs from the repository root (its out/ paths redirected to a temporary folder); the getting-started
    plans succeed."""
    code = _python_blocks(DOCS / page)[index].replace('"out/', f'"{tmp_path}/')
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    if page == "getting-started.md":
        assert run.stdout.startswith("True"), run.stdout


def _attributes(cls) -> set[str]:
    """What ``cls.name`` may name: class attributes, dataclass fields, and for the two classes whose attributes
    are set at load time, those of a loaded instance."""
    import dataclasses

    names = set(dir(cls))
    if dataclasses.is_dataclass(cls):
        names |= {f.name for f in dataclasses.fields(cls)}
    if cls is planner.Robot:
        names |= set(vars(planner.Robot.load("panda")))
    if cls is planner.CollisionModel:
        names |= set(vars(planner.load_model("panda")))
    return names


def test_docs_name_only_attributes_that_exist():
    """`CloudSettings.radius`, `Robot.pin_q`, `TrajOptSettings(barrier=...)` and the like, in the README and every
    page (prose and code), name attributes of the public class they name: a renamed field fails here, not in a
    reader's hands."""
    classes = {name: getattr(planner, name) for name in planner.__all__ if isinstance(getattr(planner, name), type)}
    known: dict[str, set[str]] = {}
    stale = []
    for page in [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]:
        text = page.read_text()
        named = re.findall(r"(?<!\w)([A-Z]\w+)\.([a-z_]\w*)", text)
        for cls, arguments in re.findall(r"(?<!\w)([A-Z]\w+)\(([^()]*)\)", text):  # Settings(field=...)
            named += [(cls, keyword) for keyword in re.findall(r"(\w+)=", arguments)]
        for cls, attribute in named:
            if cls in classes:
                known.setdefault(cls, _attributes(classes[cls]))
                if attribute not in known[cls]:
                    stale.append(f"{page.relative_to(ROOT)}: {cls}.{attribute}")
    assert not stale, "pages name attributes that do not exist:\n" + "\n".join(sorted(set(stale)))


def test_readme_first_example_runs(tmp_path):
    """The README's first Python block runs as written from the repository root (its plan file written to a
    temporary folder) and both of its plans succeed."""
    code = _python_blocks(ROOT / "README.md")[0].replace('"plan.json"', f'"{tmp_path}/plan.json"')
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = run.stdout.splitlines()
    assert lines[0].startswith("True") and lines[-1].startswith("True"), run.stdout
    assert (tmp_path / "plan.json").exists()
