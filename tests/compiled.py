"""How the suite's programs are compiled, and equality that depends on it.

tests/conftest.py compiles the suite with FAST_COMPILE_FLAGS unless XLA_FLAGS is set (see
there). Under XLA's default CPU emitters the same arithmetic gives the same bits whether
it runs as one program or as several (eager `render` is two programs, padded meshes are
other programs): the tests say so exactly. The older emitters of FAST_COMPILE_FLAGS round
a few pixels differently across program boundaries (by up to ~1e-6 on values in [0, 1]),
so there the same tests allow float32 rounding; CI runs them under the defaults too.
"""

import os

import numpy as np

FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"


def fast_compile() -> bool:
    """Whether this process compiles with the older CPU emitters (XLA_FLAGS as read at
    JAX's start-up)."""
    return "--xla_cpu_use_fusion_emitters=false" in os.environ.get("XLA_FLAGS", "")


def assert_same_pixels(actual, desired) -> None:
    """Bit-identical under XLA's default emitters; within float32 rounding (2e-6, about
    16 ulp at 1) under FAST_COMPILE_FLAGS."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    if fast_compile():
        np.testing.assert_allclose(actual, desired, rtol=0, atol=2e-6)
    else:
        np.testing.assert_array_equal(actual, desired)
