"""Building arrays from user values without compiling anything.

`jnp.asarray(x, dtype=float)` on a Python list or a float64 NumPy array, and
`jnp.broadcast_to` / `jnp.concatenate` on concrete arrays, each compile a small XLA program
the first time they meet a shape (tens of milliseconds with tracing and lowering, in every
new process). Loading a scene made about 70 of them. Concrete values are therefore
converted and shaped in NumPy and moved to the device with `jax.device_put` (which,
unlike `jnp.asarray` in current JAX, compiles nothing); values being traced (inside
`jax.jit`, `jax.grad`, ...) go through `jax.numpy` as before.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def is_traced(tree) -> bool:
    """Whether any leaf of `tree` is being traced (inside `jit`, `grad`, `vmap`, ...)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def strong_types(tree):
    """`tree` with each concrete weakly typed array (one made from a Python number, such as
    `jnp.asarray(10.0)`) as an ordinary array of its dtype, the same value.

    JAX keys a compiled program by its inputs' weak types too: a scene whose shininess was
    set with `eqx.tree_at(..., jnp.asarray(10.0))` would otherwise compile every program
    its renders and fits use a second time. Traced leaves are left as they are."""
    def strong(x):
        if isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer) and x.weak_type:
            # (Where it is, and committed there only if it was: commitment keys programs too.)
            return jax.device_put(np.asarray(x), x.sharding if x.committed else None)
        return x

    return jax.tree.map(strong, tree)


def float_dtype():
    """JAX's default float type: float32, or float64 under `jax_enable_x64`."""
    return jnp.dtype(jax.dtypes.canonicalize_dtype(float))


def as_float(x, dtype=None):
    """`jnp.asarray(x, dtype)` (default: the default float), computed on the host."""
    dtype = float_dtype() if dtype is None else jnp.dtype(dtype)
    if is_traced(x):
        return jnp.asarray(x, dtype=dtype)
    if isinstance(x, jax.Array) and x.dtype == dtype:
        return x
    return jax.device_put(np.asarray(x, dtype=dtype))


def as_int32(x):
    """`jnp.asarray(x, jnp.int32)`, computed on the host."""
    if is_traced(x):
        return jnp.asarray(x, dtype=jnp.int32)
    if isinstance(x, jax.Array) and x.dtype == jnp.int32:
        return x
    return jax.device_put(np.asarray(x, dtype=np.int32))


def broadcast(x, shape):
    """`jnp.broadcast_to(x, shape)`, computed on the host for concrete `x`."""
    if is_traced(x):
        return jnp.broadcast_to(x, shape)
    if tuple(np.shape(x)) == tuple(shape):
        return x
    return jax.device_put(np.ascontiguousarray(np.broadcast_to(np.asarray(x), shape)))


def rgba(x, name: str):
    """A colour with 3 or 4 channels (last axis) as RGBA, alpha 1 where it is missing."""
    x = as_float(x)
    if x.shape[-1:] == (3,):
        if is_traced(x):
            x = jnp.concatenate([x, jnp.ones(x.shape[:-1] + (1,), x.dtype)], axis=-1)
        else:
            host = np.asarray(x)
            x = jax.device_put(np.concatenate([host, np.ones(host.shape[:-1] + (1,), host.dtype)], axis=-1))
    if x.shape[-1:] != (4,):
        raise ValueError(f"{name} must have 3 or 4 colour channels, got shape {x.shape}")
    return x


def finite(x, name: str):
    """`x` unchanged; ValueError naming `name` if `x` is a value from the host (a number,
    list or NumPy array, not a JAX array) with a NaN, an infinity or a number beyond the
    range of JAX's default float (float32: |x| <= 3.4028235e+38), which would reach the
    renderer as inf and render NaN. JAX arrays are not looked at (no transfer back)."""
    if isinstance(x, jax.Array) or is_traced(x):
        return x
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return x  # as_float says what is wrong with it
    info = np.finfo(float_dtype())
    bad = ~(np.abs(a) <= float(info.max))
    if bad.any():
        v = float(a[bad].flat[0] if a.ndim else a)
        raise ValueError(f"{name}: {v!r} is not a finite {info.dtype.name} number "
                         f"(|x| <= {info.max.item()!r})")
    return x


def in_range(x, name: str, lo: float | None = None, hi: float | None = None, *, above: bool = False,
             also: tuple = (), what: str = "") -> None:
    """ValueError naming `name` if a concrete `x` (not being traced) holds a value below
    `lo` (at or below it, `above`), above `hi`, and not one of `also`: OpenGL's ranges,
    whose values glLight and glMaterial refuse (GL_INVALID_VALUE) rather than draw. `what`
    says whose range it is in the message."""
    if is_traced(x):
        return
    a = np.asarray(x, dtype=np.float64)
    bad = np.zeros(a.shape, bool)
    if lo is not None:
        bad |= (a <= lo) if above else (a < lo)
    if hi is not None:
        bad |= a > hi
    for v in also:
        bad &= a != v
    if bad.any():
        v = float(a[bad].flat[0] if a.ndim else a)
        low = "" if lo is None else (f"> {lo:g}" if above else f">= {lo:g}")
        high = "" if hi is None else f"<= {hi:g}"
        rule = " and ".join(r for r in (low, high) if r) + "".join(f" or {o:g}" for o in also)
        raise ValueError(f"{name}: {v:g} is outside {what or 'its range'} (must be {rule})")
