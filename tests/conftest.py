import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import compiled  # noqa: E402
import mesa_gl  # noqa: E402

# The suite keeps what it compiles in a cache directory of its own (not the user's), shared
# by the pytest workers and by the processes the tests start (the CLI, notebook kernels,
# which inherit JAXPHONG_CACHE_DIR): a program compiled once in the run is loaded, not
# compiled again, wherever else it is needed. It lives in pytest's cache folder, so a
# fresh clone starts empty and a developer's next run starts warm.
# Most of the suite's time is XLA compiling (a thousand programs, nearly all run once on a
# small image), so it compiles them for compile speed: XLA's backend optimisation level 0
# and the CPU backend's older loop emitters in place of its fusion emitters
# (`compiled.FAST_COMPILE`, as XLA_FLAGS; together 38% off the suite's wall time, 548 s ->
# 341 s). Neither changes float semantics (no fast math either way); they change the
# rounding of some sums, by about 1e-6 on values in [0, 1], a hundredth of the tolerance
# of the comparisons with OpenGL (1e-4). The parts of tests inside `compiled.as_users()`
# compile jaxphong's programs with XLA's defaults for those flags, per program
# (`jaxphong.compiled_with`, which overrides XLA_FLAGS): the tests of bit-identical
# images across programs (exact only there, see `compiled.assert_same_pixels`) and the
# OpenGL comparisons that use every lighting term, flag and material kind (teapot,
# Cornell box), so that CI compares with OpenGL what users run. (Compiled that way, a
# comparison costs 2-3x: all of them took 325 s of the 2 workers' time against 139 s.)
# An XLA_FLAGS set by the caller is left alone: `XLA_FLAGS= python -m pytest
# tests/test_mesa.py` compiles every comparison as users' programs are. A jaxlib that no
# longer knows a flag aborts on it at start-up, so the flags used are those XLA lists,
# with their defaults, in a child process (about 1.5 s); pytest-xdist's workers inherit
# the result through the environment.
if "XLA_FLAGS" not in os.environ:
    _defaults = compiled.xla_defaults(compiled.FAST_COMPILE)
    os.environ["XLA_FLAGS"] = compiled.xla_flags({k: v for k, v in compiled.FAST_COMPILE.items() if k in _defaults})
    os.environ[compiled.USERS_OPTIONS_VARIABLE] = json.dumps(_defaults)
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
