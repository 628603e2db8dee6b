"""The walkthrough notebooks: each runs top to bottom in a clean kernel and draws its figures, and the committed
copies carry those figures (a reader on the repository page sees them) within a size a page loads.

Execution runs a copy in a temporary folder (``problems/`` and ``docs/`` linked in, ``out/`` its own), so the
repository is not written; ``make notebooks`` (``notebooks/run.py``) regenerates the committed outputs.
"""

import importlib.util
import re
import shutil
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
IDS = [p.stem for p in NOTEBOOKS]

_spec = importlib.util.spec_from_file_location("notebooks_run", ROOT / "notebooks" / "run.py")
run = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(run)

REGENERATE = "run `make notebooks` and commit the notebooks with their outputs"


def _code(nb) -> str:
    return "\n".join(cell.source for cell in nb.cells if cell.cell_type == "code")


def test_one_walkthrough_per_capability():
    assert IDS == [
        "01_learned_sdf",
        "02_symbolic_gradients",
        "03_trajopt",
        "04_pointcloud",
        "05_reactive",
        "06_pose_goals_and_new_robot",
        "07_pick_and_place",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_committed_notebook_shows_its_figures(path):
    size = path.stat().st_size
    assert size < run.MAX_BYTES, f"{path.name} is {size / 1000:.0f} KB (limit {run.MAX_BYTES // 1000} KB)"
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert run.image_outputs(nb), f"{path.name} has no figure in its outputs: {REGENERATE}"
    code_cells = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert all(cell.get("execution_count") for cell in code_cells), f"{path.name} was not run to the end: {REGENERATE}"
    errors = [o for cell in code_cells for o in cell.get("outputs", []) if o.output_type == "error"]
    assert not errors, f"{path.name} was committed with an error output"
    assert sum(cell.cell_type == "markdown" for cell in nb.cells) >= 3, "a walkthrough explains itself in markdown"
    # a forced backend (matplotlib.use("Agg")) shows no figure in Jupyter: draw inline
    assert not re.search(r"matplotlib\.use\(|switch_backend\(", _code(nb)), f"{path.name} forces a matplotlib backend"
    assert "import planner" in _code(nb)
    figure = ROOT / "docs" / f"notebook_{path.stem}.png"
    assert figure.is_file(), f"docs/{figure.name} is missing: {REGENERATE}"
    assert figure.read_bytes() == run.image_outputs(nb)[0], f"docs/{figure.name} is not the notebook's first figure"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_executes_and_draws(path, tmp_path):
    for name in ("problems", "docs"):  # read-only inputs of the notebooks
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    copy = tmp_path / path.name
    shutil.copyfile(path, copy)
    before = path.read_bytes()
    nb = run.execute(copy, cwd=tmp_path)  # raises CellExecutionError, with the cell and traceback, if a cell fails
    assert run.image_outputs(nb), f"{path.name} ran but displayed no image/png figure"
    assert path.read_bytes() == before  # the committed notebook was not written
