"""Run every notebook top to bottom and save it with its outputs (what a reader sees on a
code host without running anything):

    python notebooks/refresh.py [NAME ...]

tests/test_notebooks.py runs them again and checks their results; this only writes them.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import nbclient
import nbformat

HERE = Path(__file__).resolve().parent


def refresh(path: Path) -> float:
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    nbclient.NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}
    ).execute()
    for cell in nb.cells:  # no machine-specific noise in the diff
        cell.get("metadata", {}).pop("execution", None)
    nbformat.write(nb, path)
    return time.perf_counter() - t0


if __name__ == "__main__":
    names = sys.argv[1:] or [p.stem for p in sorted(HERE.glob("*.ipynb"))]
    for name in names:
        print(f"{name}: {refresh(HERE / f'{name}.ipynb'):.0f} s", flush=True)
