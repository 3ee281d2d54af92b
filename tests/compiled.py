"""How the suite's programs are compiled, and equality that depends on it.

tests/conftest.py compiles the suite with FAST_COMPILE (as XLA_FLAGS) unless XLA_FLAGS is
set; inside `as_users()` jaxphong's programs compile as users' programs do (XLA's
defaults for the same flags, per program: `jaxphong.compiled_with`), which the tests of
bit-identical images and some comparisons with OpenGL use. Under XLA's default CPU
emitters the same arithmetic gives the same bits whether it runs as one program or as
several (eager `render` is two programs, padded meshes are other programs): those tests
say so exactly. The older emitters of FAST_COMPILE round a few pixels differently across
program boundaries (by up to ~1e-6 on values in [0, 1]), so `assert_same_pixels` allows
float32 rounding there.
"""

import json
import os
import re
import subprocess
import sys

import numpy as np

# XLA's backend optimisation level 0 and the CPU backend's older loop emitters: a render
# compiles 2-3x faster and runs ~5x slower (bunny 96x96 phong: 3.2 s / 0.36 s against
# 8.4 s / 0.06 s at XLA's defaults).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}


def xla_flags(options: dict) -> str:
    """`options` as XLA_FLAGS text: `--name=value`, booleans as XLA spells them."""
    return " ".join(f"--{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in options.items())


def xla_defaults(names) -> dict:
    """XLA's default value of each flag in `names` that this jaxlib knows, parsed as
    FAST_COMPILE's values are typed. XLA prints its flags with their defaults when
    XLA_FLAGS is `--help` (and aborts: a child process, about 1.5 s)."""
    r = subprocess.run([sys.executable, "-c", "import jax; jax.numpy.zeros(1)"], capture_output=True, text=True,
                       env=dict(os.environ, XLA_FLAGS="--help", JAX_PLATFORMS="cpu"), timeout=120)
    found = {}
    for name in names:
        m = re.search(rf"--{name}=(\S+)\s", r.stderr)
        if m:
            text = m.group(1)
            found[name] = text == "true" if text in ("true", "false") else int(text)
    return found


USERS_OPTIONS_VARIABLE = "JAXPHONG_SUITE_USERS_OPTIONS"  # set by conftest.py, read by pytest's workers


def users_options() -> dict:
    """The per-program options under which programs compile as users' do: XLA's defaults
    for the flags the suite changed ({} when it changed none)."""
    return json.loads(os.environ.get(USERS_OPTIONS_VARIABLE, "{}"))


def as_users():
    """A block inside which jaxphong's programs compile as users' do
    (`jaxphong.compiled_with(**users_options())`)."""
    import jaxphong as jp  # not at import: conftest.py sets XLA_FLAGS first

    return jp.compiled_with(**users_options())


def fast_compile() -> bool:
    """Whether jaxphong's programs compiled here use the older CPU emitters."""
    import jaxphong as jp  # not at import: conftest.py sets XLA_FLAGS first

    option = jp.compiler_options().get("xla_cpu_use_fusion_emitters")
    if option is not None:
        return not option
    return xla_flags({"xla_cpu_use_fusion_emitters": False}) in os.environ.get("XLA_FLAGS", "")


def assert_same_pixels(actual, desired) -> None:
    """Bit-identical under XLA's default emitters; within float32 rounding (2e-6, about
    16 ulp at 1) under FAST_COMPILE."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    if fast_compile():
        np.testing.assert_allclose(actual, desired, rtol=0, atol=2e-6)
    else:
        np.testing.assert_array_equal(actual, desired)
