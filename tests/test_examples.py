"""The example notebooks run (issue 6: each executes at a small resolution in the test suite,
``JAXSPH_EXAMPLES_QUICK=1``, and shows its figures)."""
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("name, figures", [("dam_break", 3), ("coupled_rajar", 2), ("calibrate_lobovsky", 2)])
def test_notebook_executes_and_shows_its_figures(name, figures, monkeypatch):
    nb = nbformat.read(EXAMPLES / f"{name}.ipynb", as_version=4)
    monkeypatch.setenv("JAXSPH_EXAMPLES_QUICK", "1")  # the kernel inherits the environment
    NotebookClient(nb, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": str(EXAMPLES)}}).execute()  # raises on a cell's error
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= figures
    assert not [o for o in outputs if o.get("output_type") == "error"]
