"""The notebooks run top to bottom (their own cells assert what they show)."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

HERE = os.path.join(os.path.dirname(__file__), "..", "notebooks")


@pytest.mark.parametrize("name", ["01_recover_material.ipynb", "02_speed_vs_accuracy.ipynb",
                                  "03_where_methods_fail.ipynb"])
def test_notebook_executes(name, tmp_path, monkeypatch):
    # The kernel, a process of this environment, finds `benchmarks.suite` (not installed)
    # in the repository root.
    root = os.path.dirname(os.path.abspath(HERE))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])]))
    nb = nbformat.read(os.path.join(HERE, name), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


@pytest.mark.parametrize("name", ["01_recover_material.ipynb", "02_speed_vs_accuracy.ipynb",
                                  "03_where_methods_fail.ipynb"])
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
