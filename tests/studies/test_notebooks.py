"""The analysis notebooks execute end to end at their smoke size (issue 7).

Each notebook in ``notebooks/`` runs in a fresh Jupyter kernel (nbclient) with
``TTAVO_SMOKE=1``, which selects small scenario counts and durations (each notebook
prints the size it ran at). Any cell that raises fails the test. A second, cheap test
checks the committed copies: executed in order, with outputs, no errors, < 2 MB.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = (
    "01_paper_reproduction.ipynb",
    "02_sensitivity.ipynb",
    "03_tuning.ipynb",
)
CELL_TIMEOUT_S = 900  # generous: compilation on a loaded 2-core machine
MAX_BYTES = 2_000_000


def _code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_executes_at_smoke_size(name, monkeypatch):
    nb = nbformat.read(NOTEBOOK_DIR / name, as_version=4)
    for cell in _code_cells(nb):  # execute from scratch
        cell.outputs = []
        cell.execution_count = None
    # The kernel inherits this environment.
    monkeypatch.setenv("TTAVO_SMOKE", "1")
    monkeypatch.delenv("TTAVO_NB_CACHE", raising=False)  # no stale resumed sweeps
    monkeypatch.setenv("MPLBACKEND", "Agg")
    path = os.environ.get("PYTHONPATH", "")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(ROOT), path) if p))
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - start
    print(f"{name}: {elapsed:.0f} s at smoke size")

    text = "".join(
        o.get("text", "")
        for c in _code_cells(nb)
        for o in c.outputs
        if o.output_type == "stream"
    )
    assert "size: smoke" in text, "the notebook did not pick up TTAVO_SMOKE=1"
    images = sum(
        "image/png" in o.get("data", {}) for c in _code_cells(nb) for o in c.outputs
    )
    assert images >= 3, f"{name}: only {images} figures rendered"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_has_outputs(name):
    path = NOTEBOOK_DIR / name
    assert path.stat().st_size < MAX_BYTES, f"{name} is {path.stat().st_size} bytes"
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    cells = _code_cells(nb)
    counts = [c.execution_count for c in cells]
    assert None not in counts, f"{name}: unexecuted cells in the committed copy"
    assert counts == sorted(counts), f"{name}: cells executed out of order"
    errors = [o for c in cells for o in c.outputs if o.output_type == "error"]
    assert not errors, f"{name}: committed with an error output"
    assert nb.cells[0].cell_type == "markdown"
