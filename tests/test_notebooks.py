"""The notebooks run top to bottom (their own cells assert what they show)."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

HERE = os.path.join(os.path.dirname(__file__), "..", "notebooks")


NAMES = ["01_recover_material.ipynb", "02_speed_vs_accuracy.ipynb", "03_where_methods_fail.ipynb",
         "04_recover_texture.ipynb"]


@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes(name):
    # As a user's Jupyter runs it: in notebooks/, with no path of the repository's added
    # (notebooks 02 and 03 put the repository root, for `benchmarks`, on their own path).
    # The cells write no files there.
    nb = nbformat.read(os.path.join(HERE, name), as_version=4)
    before = set(os.listdir(HERE)) - {"__pycache__"}
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": HERE}}).execute()
    assert set(os.listdir(HERE)) - {"__pycache__"} == before, "a notebook wrote into notebooks/"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_committed_with_outputs_of_its_code(name):
    import sys
    sys.path.insert(0, HERE)
    from make_notebooks import code_sha256

    nb = nbformat.read(os.path.join(HERE, name), as_version=4)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert outputs and not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure"
    # Made by `python notebooks/make_notebooks.py` from the code it now holds ...
    assert nb.metadata.get("code_sha256") == code_sha256(nb), \
        f"{name}: its code changed after its outputs were made; run python notebooks/make_notebooks.py"
    # ... and that is the code make_notebooks.py writes (an edit there without a re-run
    # would leave the committed notebook behind).
    from make_notebooks import notebooks
    cells = [(c.cell_type, c.source) for c in nb.cells]
    expected = [("markdown" if kind == "md" else "code", src) for kind, src in notebooks()[name]]
    assert cells == expected, f"{name}: differs from notebooks/make_notebooks.py; run it"
