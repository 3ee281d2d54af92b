"""Mesa llvmpipe timing, run inside `tests/mesa_gl.py`'s worker process.

This module imports only NumPy, time and mesa_gl (never JAX): the worker must keep
Mesa's LLVM apart from XLA's. The scene's arrays travel to the worker once per case
(`mesa_gl.scene_data`); the worker then times `mesa_gl._render_data` — the very drawing
code the conformance tests compare against — so the figure is what one image costs a
PyOpenGL user with client-side vertex arrays: building the per-corner arrays, an FBO
with a float32 colour buffer, glDrawArrays, glFinish and glReadPixels into NumPy. The
pickling between processes is not timed (a user drawing in-process does not pay it).
The first call (context start, shader compilation, llvmpipe's JIT) is reported apart.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

_TESTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests")


def _mesa_gl():
    if _TESTS not in sys.path:
        sys.path.insert(0, _TESTS)
    import mesa_gl
    return mesa_gl


def time_in_worker(data: dict, repeats: int, min_seconds: float = 0.0) -> dict:
    """Runs in the worker: first call apart, two untimed warm-up calls, then at least
    `repeats` warm calls and more until they add up to `min_seconds` (the rule of
    `common.median_time`, restated here: this module must not import the package)."""
    mesa_gl = _mesa_gl()
    t = time.perf_counter()
    mesa_gl._render_data(data)
    first = time.perf_counter() - t
    for _ in range(2):
        mesa_gl._render_data(data)
    times = []
    while len(times) < repeats or (sum(times) < min_seconds and len(times) < 500):
        t = time.perf_counter()
        mesa_gl._render_data(data)
        times.append(time.perf_counter() - t)
    q = statistics.quantiles(times, n=4) if len(times) > 1 else [times[0]] * 3
    return {"mesa_first_ms": 1e3 * first, "mesa_ms": 1e3 * statistics.median(times),
            "mesa_n": len(times), "mesa_iqr_ms": f"{1e3 * q[0]:.3g}-{1e3 * q[2]:.3g}"}


def available() -> tuple[bool, str, str]:
    """(available, why not, renderer string) — starts the worker if needed."""
    try:
        mesa_gl = _mesa_gl()
    except Exception as e:  # PyOpenGL missing
        return False, f"{type(e).__name__}: {e}", ""
    ok = mesa_gl.available()
    return ok, mesa_gl.why_unavailable(), mesa_gl.renderer_string()


def time_scene(scene, repeats: int, min_seconds: float = 0.0) -> dict:
    """Time a jaxphong `Scene` drawn by Mesa (called in the driver; work done in the worker)."""
    mesa_gl = _mesa_gl()
    return mesa_gl._worker().apply(time_in_worker, (mesa_gl.scene_data(scene), repeats, min_seconds))
