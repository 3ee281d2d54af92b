"""The notebooks run top to bottom (their own cells assert what they show)."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

HERE = os.path.join(os.path.dirname(__file__), "..", "notebooks")


@pytest.mark.parametrize("name", ["01_recover_material.ipynb", "02_speed_vs_accuracy.ipynb",
                                  "03_where_methods_fail.ipynb"])
def test_notebook_executes(name, tmp_path):
    nb = nbformat.read(os.path.join(HERE, name), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
