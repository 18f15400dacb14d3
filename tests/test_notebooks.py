"""The notebooks run headless at ``tiny`` scale (DESIGN §6): each executes top to bottom without an error.

Each runs in a fresh kernel of this interpreter, with its data and models in a temporary folder and
interactive (JSON) figures instead of kaleido PNGs, which would start a browser. The saved outputs
in the files are not touched.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


def test_notebooks_exist():
    assert len(NOTEBOOKS) >= 5, [p.name for p in NOTEBOOKS]


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_at_tiny_scale(path, tmp_path, monkeypatch):
    monkeypatch.setenv("VIPRIG_SCALE", "tiny")
    monkeypatch.setenv("VIPRIG_WORK", str(tmp_path))
    monkeypatch.setenv("VIPRIG_FIGURES", "interactive")
    monkeypatch.setenv("PYOPENGL_PLATFORM", "egl")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()  # raises CellExecutionError, with the cell's traceback, on the first failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
