"""Mesa llvmpipe timing, run inside `tests/mesa_gl.py`'s worker process.

This module imports only mesa_gl (with NumPy) and `common` (never JAX): the worker must keep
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
import sys

from .common import median_time, spread

_TESTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests")


def _mesa_gl():
    if _TESTS not in sys.path:
        sys.path.insert(0, _TESTS)
    import mesa_gl
    return mesa_gl


def time_in_worker(data: dict, repeats: int, min_seconds: float = 0.0) -> dict:
    """Runs in the worker: the timing rule of jaxphong's figures (`common.median_time`:
    first call apart, two untimed warm-up calls, then at least `repeats` warm calls and
    more until they add up to `min_seconds`)."""
    mesa_gl = _mesa_gl()
    first, median, times = median_time(lambda: mesa_gl._render_data(data), repeats, min_seconds=min_seconds)
    return {"mesa_first_ms": 1e3 * first, "mesa_ms": 1e3 * median,
            "mesa_n": len(times), "mesa_iqr_ms": spread(times)}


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
