"""Where a notebook's time goes: each code cell's wall time, on an empty cache and again warm.

    python -m benchmarks.notebook_times [NAME ...] [--runs 2]

Runs each notebook of `notebooks/` (default: all of them) top to bottom in a new kernel in
that folder, as Jupyter and `tests/test_notebooks.py` do, with a compilation cache folder
of its own that starts empty: the first run is a new user's, the next ones a user's who runs the notebook again.
Prints every code cell's wall time (from the kernel's execution timestamps, which
nbclient records in the cell's metadata) and the whole run's, with the cell's first line.
The kernel inherits this process's environment, `XLA_FLAGS` included: set them as the
runs to compare were set. The notebooks write no files.
"""

from __future__ import annotations

import argparse
import datetime
import os
import tempfile
import time

HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "notebooks")
NOTEBOOKS = sorted(n for n in os.listdir(HERE) if n.endswith(".ipynb"))


def _seconds(cell) -> float | None:
    run = cell.metadata.get("execution", {})
    start, end = run.get("iopub.execute_input"), run.get("shell.execute_reply")
    if not (start and end):
        return None
    parse = lambda s: datetime.datetime.fromisoformat(s.replace("Z", "+00:00"))
    return (parse(end) - parse(start)).total_seconds()


def run_once(name: str, cache: str) -> tuple[float, list]:
    """(whole wall time, [(cell seconds, first line)]) of one run of notebook `name`."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(os.path.join(HERE, name), as_version=4)
    previous = os.environ.get("JAXPHONG_CACHE_DIR")
    os.environ["JAXPHONG_CACHE_DIR"] = cache  # the kernel inherits it; `jp.enable_cache()` reads it
    try:
        start = time.perf_counter()
        NotebookClient(nb, timeout=1200, kernel_name="python3", resources={"metadata": {"path": HERE}}).execute()
        wall = time.perf_counter() - start
    finally:
        if previous is None:
            os.environ.pop("JAXPHONG_CACHE_DIR")
        else:
            os.environ["JAXPHONG_CACHE_DIR"] = previous
    cells = [(_seconds(c), (c.source.strip().splitlines() or [""])[0]) for c in nb.cells if c.cell_type == "code"]
    return wall, cells


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("names", nargs="*", default=list(NOTEBOOKS), help="notebook file names (default: all)")
    parser.add_argument("--runs", type=int, default=2, help="runs of each notebook on its one cache (default 2)")
    args = parser.parse_args()
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    for name in args.names:
        with tempfile.TemporaryDirectory() as cache:
            for run in range(args.runs):
                wall, cells = run_once(name, cache)
                print(f"\n{name}, run {run + 1} ({'empty' if run == 0 else 'warm'} cache): {wall:.1f} s")
                for seconds, line in cells:
                    shown = "    ?" if seconds is None else f"{seconds:5.1f}"
                    print(f"  {shown} s  {line[:90]}")


if __name__ == "__main__":
    main()
