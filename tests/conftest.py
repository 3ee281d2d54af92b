import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import mesa_gl  # noqa: E402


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
