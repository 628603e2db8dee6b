"""The README's layout block names every module and subpackage, so the map cannot drift from the code."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_layout_lists_every_module():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Layout", 1)[1].split("```")[1]
    named = set(re.findall(r"[\w]+\.py", block)) | set(re.findall(r"planner/(\w+)/", block))
    package = ROOT / "planner"
    modules = {p.name for p in package.glob("*.py")}
    subpackages = {p.name for p in package.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert modules - named == set(), f"modules missing from the README layout: {sorted(modules - named)}"
    assert subpackages - named == set(), f"subpackages missing from the README layout: {sorted(subpackages - named)}"
