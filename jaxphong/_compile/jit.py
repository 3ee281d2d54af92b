"""`jit` and `filter_jit`: `jax.jit` and `equinox.filter_jit` with the XLA options under which jaxphong is fast.

Why: recent XLA CPU backends (measured with jaxlib 0.10.2) hand small contractions and reductions to a
library ("ynn fusions"). For this renderer's shapes that is slow: reducing a (16384, 4)
gradient to (4,) takes 0.36 ms instead of 0.1 ms, and the backward pass of a material
fit at 128x128 (suzanne, phong) 4.1 ms instead of 0.9 ms, because every parameter that
all pixels share is summed over them. jaxphong's own forward code writes its length-3
dot products out (`_math.dot3`) so it does not depend on this; the reductions that
`jax.grad` emits cannot be written out, so they need the option.

The option is passed per compiled function (jax.jit's `compiler_options`), so nothing
else in the process changes; `XLA_FLAGS` is left alone. Where the installed jaxlib does
not know the option (older than the library fusions), `jit` compiles without it.

`compiled_with(**options)` adds XLA options for the programs these wrappers compile
inside a block (per program they override `XLA_FLAGS`): the test suite compiles for
compile speed process-wide and, with it, compiles the programs it compares with OpenGL
as users' programs are compiled.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools

import equinox as eqx
import jax
import jax.numpy as jnp

_WANTED = {"xla_cpu_experimental_ynn_fusion_type": ""}  # no library fusions on the CPU
_added: contextvars.ContextVar[tuple] = contextvars.ContextVar("jaxphong_compiler_options", default=())


@functools.cache
def _accepted() -> tuple:
    try:
        # (An abstract argument: a concrete one would run programs of its own to be made.)
        jax.jit(lambda x: x + 1, compiler_options=_WANTED).lower(jax.ShapeDtypeStruct((2,), jnp.float32)).compile()
    except Exception:  # an unknown option (older jaxlib) or no compiler_options argument
        return ()
    return tuple(_WANTED.items())


def compiler_options() -> dict:
    """The XLA compiler options `jit` passes: {} where this jaxlib does not accept them
    (and any that `compiled_with` adds)."""
    return dict(_accepted() + _added.get())


def options_key() -> tuple:
    """`compiler_options()` as a hashable key, the same for the same options however
    they were added."""
    return tuple(sorted(compiler_options().items()))


@contextlib.contextmanager
def compiled_with(**options):
    """Inside the block, `jit`, `filter_jit` and the library's own programs compile with
    these XLA options too, e.g. `compiled_with(xla_backend_optimization_level=0)` for
    programs that run once (a render compiles 2-3x faster and runs ~5x slower; see the
    compilation page). Per program they override `XLA_FLAGS`.

    Programs already compiled with other options are not reused: each set of options
    compiles (and caches) its own. `jit` reads the options when it wraps a function,
    `filter_jit` at each call. An option XLA does not know fails at compilation.
    """
    token = _added.set(_added.get() + tuple(options.items()))
    try:
        yield
    finally:
        _added.reset(token)


def jit(fun=None, **jit_kwargs):
    """`jax.jit(fun, compiler_options=compiler_options(), **jit_kwargs)`.

    Use it as `jp.jit(jp.render)(scene)` or as a decorator. Plain `jax.jit` works too
    (on the CPU the backward pass is then ~2-4x slower, see the module docstring).
    """
    if fun is None:
        return functools.partial(jit, **jit_kwargs)
    options = {**compiler_options(), **jit_kwargs.pop("compiler_options", {})}
    return jax.jit(fun, compiler_options=options or None, **jit_kwargs)


def filter_jit(fun):
    """`equinox.filter_jit` with `compiler_options()`, for functions of pytrees that hold
    non-array leaves (solvers, problems); built at the first call, so that decorating
    at import compiles nothing, and once for each set of options (`compiled_with`)."""
    compiled = {}

    @functools.wraps(fun)
    def call(*args, **kwargs):
        key = options_key()
        if key not in compiled:
            compiled[key] = eqx.filter_jit(fun, compiler_options=dict(key) or None)
        return compiled[key](*args, **kwargs)

    return call

