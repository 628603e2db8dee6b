"""Execute the walkthrough notebooks and write them back with their outputs (``make notebooks``).

Each notebook runs top to bottom in a fresh ``python3`` kernel whose working directory is the repository root;
the executed notebook replaces the old one atomically (a temporary beside it, then ``os.replace``), so a failed
run leaves the committed notebook as it was. The first figure of each is also written to
``docs/notebook_<name>.png``. Prints each notebook's execution time and size.

    python notebooks/run.py                    # every notebooks/*.ipynb
    python notebooks/run.py 03_trajopt ...     # some of them (name, with or without .ipynb)

``tests/test_notebooks.py`` uses ``execute`` and ``image_outputs`` from here.
"""

from __future__ import annotations

import argparse
import base64
import os
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
DOCS = ROOT / "docs"
CELL_TIMEOUT = 600  # s per cell
MAX_BYTES = 500_000  # a committed notebook stays below this (tests/test_notebooks.py holds it)


def notebook_paths(names: list[str] | None = None) -> list[Path]:
    """The notebooks named (all of ``notebooks/*.ipynb`` when none are), in name order."""
    if not names:
        return sorted(NOTEBOOKS.glob("*.ipynb"))
    paths = [NOTEBOOKS / (n if n.endswith(".ipynb") else f"{n}.ipynb") for n in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise SystemExit(f"no such notebook: {', '.join(missing)}")
    return paths


def execute(path: Path, cwd: Path = ROOT, timeout: int = CELL_TIMEOUT) -> nbformat.NotebookNode:
    """The notebook at ``path`` executed in a fresh kernel started in ``cwd``; a cell that raises stops the run
    with ``nbclient.exceptions.CellExecutionError``. One BLAS/OpenMP thread unless the caller set more."""
    nb = nbformat.read(path, as_version=4)
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}  # the kernel's inline backend draws
    env.setdefault("OMP_NUM_THREADS", "1")
    client = NotebookClient(
        nb, timeout=timeout, kernel_name="python3", record_timing=False, resources={"metadata": {"path": str(cwd)}}
    )
    client.execute(cwd=str(cwd), env=env)
    return nb


def image_outputs(nb: nbformat.NotebookNode) -> list[bytes]:
    """The PNG images the notebook's code cells display, in order."""
    return [
        base64.b64decode(output["data"]["image/png"])
        for cell in nb.cells
        if cell.cell_type == "code"
        for output in cell.get("outputs", [])
        if output.get("output_type") in ("display_data", "execute_result") and "image/png" in output.get("data", {})
    ]


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary beside ``path``, then rename it over ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to run (default: all)")
    args = parser.parse_args(argv)
    failed = []
    for path in notebook_paths(args.names):
        t0 = time.perf_counter()
        try:
            nb = execute(path)
        except Exception as exc:  # the committed notebook stays as it was
            print(f"{path.name}: FAILED after {time.perf_counter() - t0:.1f} s\n{exc}", file=sys.stderr)
            failed.append(path.name)
            continue
        seconds = time.perf_counter() - t0
        text = nbformat.writes(nb) + "\n"
        write_atomic(path, text.encode())
        images = image_outputs(nb)
        if images:
            write_atomic(DOCS / f"notebook_{path.stem}.png", images[0])
        size = len(text.encode())
        warn = f"  (over {MAX_BYTES // 1000} KB)" if size >= MAX_BYTES else ""
        print(f"{path.name}: {seconds:.1f} s, {size / 1000:.0f} KB, {len(images)} figures{warn}")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
