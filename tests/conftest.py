import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import mesa_gl  # noqa: E402

# The suite keeps what it compiles in a cache directory of its own (not the user's), shared
# by the pytest workers and by the processes the tests start (the CLI, notebook kernels,
# which inherit JAXPHONG_CACHE_DIR): a program compiled once in the run is loaded, not
# compiled again, wherever else it is needed. It lives in pytest's cache folder, so a
# fresh clone starts empty and a developer's next run starts warm.
# Most of the suite's time is XLA compiling (hundreds of programs, nearly all run once on a
# small image). XLA's backend optimisation level 0 compiles them in about two thirds of the
# CPU time; it changes no float semantics (no fast math either way), only the rounding of
# some sums (renders differ by ~1e-6, far inside every tolerance here). An XLA_FLAGS set
# by the caller is left alone: `XLA_FLAGS= python -m pytest` runs at full optimisation,
# as users' programs do, and CI runs the OpenGL comparisons that way too (`.ci/run`).
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
os.environ.setdefault("JAXPHONG_CACHE_DIR", os.path.join(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))), ".pytest_cache", "jaxphong-compilation"))
import jaxphong  # noqa: E402

jaxphong.enable_cache()


@pytest.fixture(scope="session")
def mesa():
    """The Mesa reference renderer; skips without Mesa unless JAXPHONG_REQUIRE_MESA=1."""
    if not mesa_gl.available():
        msg = f"Mesa's OpenGL (llvmpipe via EGL) is unavailable: {mesa_gl.why_unavailable()}"
        if os.environ.get("JAXPHONG_REQUIRE_MESA") == "1":
            pytest.fail(msg + " (JAXPHONG_REQUIRE_MESA=1)")
        pytest.skip(msg)
    return mesa_gl


@pytest.fixture
def rng():
    return np.random.default_rng(0)


# Every XLA CPU executable keeps its LLVM-JIT memory mappings while JAX caches it (a render
# ~1,200, a fit ~850). One pytest worker compiles hundreds, and past Linux's
# vm.max_map_count (65,530 here) XLA's next compilation fails and the worker segfaults
# (CI: "worker 'gw0' crashed" at the suite's last test). Clearing the caches returns the
# mappings; doing it only near the limit keeps the reuse of compilations between tests.
_MAPS = "/proc/self/maps"
_MAPS_CLEAR_AT = 30_000


def _mappings() -> int:
    with open(_MAPS) as f:
        return sum(1 for _ in f)


@pytest.fixture(autouse=True)
def _bounded_jit_mappings():
    yield
    if os.path.exists(_MAPS) and _mappings() > _MAPS_CLEAR_AT:
        import gc

        import jax
        jax.clear_caches()
        gc.collect()
