"""Traced programs kept on disk, so that a new process skips JAX's tracing and lowering.

The compilation cache (`enable_cache`) keeps XLA's work, but a new process still traces
each function to a jaxpr and lowers it to StableHLO before it can look the compiled
program up: about a second for a fit. `kept_call` keeps that lowered program too, with
`jax.export`, in the same cache folder: a later process deserialises it (milliseconds),
and XLA's compiled code comes from the compilation cache.

What keys a kept program, so that a different computation can never be loaded in its
place: the function's name; the structure of its arguments (the pytree definition, with
the values of every static field and every non-array leaf); each array's shape, dtype and
weak type; JAX's float64 setting; the versions of jax, jaxlib, equinox, lineax, optimistix
and optax; and a hash of the source files of `jaxphong` and of the package that defines
the kept function (`fitting`, for the solver's programs), so that any edit of
the code traces afresh. Without an enabled cache, or with any traced argument (inside
`jit`, `grad`, `vmap`), `kept_call` is a plain `jp.filter_jit` call.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import re

import jax
import numpy as np

from . import _cache
from ._arrays import is_traced
from ._io import atomic_write_bytes
from ._jit import filter_jit, jit, options_key
from ._versions import package_versions

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_memory: dict = {}  # in-process: signature -> compiled callable
_plain: dict = {}
_failed: set = set()
_LAPACK = [f"lapack_{p}{op}_ffi" for p in "sdcz" for op in ("geqrf", "ormqr", "orgqr", "potrf", "getrf", "gesdd",
                                                                "syevd", "trsm")]


@functools.cache
def _environment(package_dir: str) -> str:
    """Versions and the source hash of jaxphong and of `package_dir` (where the kept
    function is defined): what makes a kept program stale."""
    versions = [f"{name}={version or '?'}" for name, version in package_versions(
        ("jax", "jaxlib", "equinox", "lineax", "optimistix", "optax", "numpy")).items()]
    digest = hashlib.sha256()
    here = os.path.dirname(os.path.abspath(__file__))
    for folder in sorted({here, package_dir}):
        for name in sorted(os.listdir(folder)):
            if name.endswith(".py"):
                with open(os.path.join(folder, name), "rb") as f:
                    digest.update(name.encode() + b"\0" + f.read() + b"\0")
    flags = {k: jax.config.values.get(k) for k in ("jax_enable_x64", "jax_default_matmul_precision",
                                                  "jax_numpy_dtype_promotion", "jax_numpy_rank_promotion")}
    return " ".join(versions) + f" {sorted(flags.items())} src={digest.hexdigest()}"


def _is_array(x) -> bool:
    return isinstance(x, (jax.Array, np.ndarray, np.generic))


def _leaf_key(x):
    if _is_array(x):
        return ("array", tuple(np.shape(x)), str(x.dtype), bool(getattr(x, "weak_type", False)))
    if callable(x):
        return ("callable", getattr(x, "__module__", ""), getattr(x, "__qualname__", type(x).__qualname__))
    return ("value", type(x).__module__, type(x).__qualname__, _ADDRESS.sub("", repr(x)))


def _memory_key(x):
    """A cheap in-process stand-in for `_leaf_key` (called at every step of a fit)."""
    if isinstance(x, jax.Array):
        return (x.shape, x.dtype, x.weak_type)
    if isinstance(x, (np.ndarray, np.generic)):
        return (x.shape, x.dtype, False)
    try:
        hash(x)
    except TypeError:
        return (type(x), _ADDRESS.sub("", repr(x)))
    return (type(x), x)


def kept_call(name: str, fun, *args):
    """`fun(*args)` as one compiled program (compiled with `jp.jit`'s options), its
    lowered form kept on disk while the compilation cache is enabled.

    `fun` must return a tuple of arrays. Arguments are pytrees; array leaves are the
    program's inputs, everything else (static fields, numbers, functions) is fixed in it.
    """
    leaves, treedef = jax.tree.flatten(args)
    folder = _cache._state["path"]
    if folder is None or name in _failed or is_traced(leaves):
        return _plain_call(name, fun, args)
    signature = (name, treedef, tuple(_memory_key(x) for x in leaves), options_key())
    arrays = [x for x in leaves if _is_array(x)]
    compiled = _memory.get(signature)
    if compiled is None:
        try:
            compiled = _load_or_export(folder, name, fun, leaves, treedef, tuple(_leaf_key(x) for x in leaves))
            out = compiled(*arrays)
        except Exception:  # export or its first call refused something: trace as usual
            _failed.add(name)
            return _plain_call(name, fun, args)
        _memory[signature] = compiled
        return out
    return compiled(*arrays)


def _named(name: str, fun):
    """`fun` under the kept name, which JAX's compile logs and monitoring events then show
    (`JAX_LOG_COMPILES=1`: "Finished XLA compilation of jit(visibility)")."""
    fun.__name__ = fun.__qualname__ = name.replace("-", "_")
    return fun


def _plain_call(name, fun, args):
    if name not in _plain:
        _plain[name] = filter_jit(_named(name, lambda *a: tuple(fun(*a))))
    return _plain[name](*args)


def _load_or_export(folder, name, fun, leaves, treedef, keys):
    source = os.path.dirname(os.path.abspath(inspect.getfile(fun)))
    text = repr((name, _ADDRESS.sub("", str(treedef)), keys, _environment(source)))
    path = os.path.join(folder, f"trace-{name}-{hashlib.sha256(text.encode()).hexdigest()[:40]}.jaxexport")
    exported = None
    if os.path.exists(path):
        try:
            with open(path, "rb") as f:
                exported = jax.export.deserialize(bytearray(f.read()))
        except Exception:  # unreadable or from an incompatible JAX: export again
            exported = None
    if exported is None:
        is_array = [_is_array(x) for x in leaves]
        static = [x for x, a in zip(leaves, is_array) if not a]

        def flat(*arrays):
            arrays, fixed = iter(arrays), iter(static)
            full = [next(arrays) if a else next(fixed) for a in is_array]
            return tuple(fun(*jax.tree.unflatten(treedef, full)))

        _named(name, flat)
        specs = [jax.ShapeDtypeStruct(np.shape(x), x.dtype, weak_type=bool(getattr(x, "weak_type", False)))
                 for x, a in zip(leaves, is_array) if a]
        # LAPACK's custom calls (the solvers' QR) carry no cross-version guarantee: safe
        # here, since the key holds the exact jaxlib version.
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in _LAPACK]
        serialized = bytes(jax.export.export(jax.jit(flat), disabled_checks=checks)(*specs).serialize())
        # Run what a later process will load, so that both compile the same module (and
        # share one entry of the compilation cache).
        exported = jax.export.deserialize(bytearray(serialized))
        try:
            _evict(folder)
            atomic_write_bytes(path, serialized)
        except OSError:
            pass  # the cache folder went away or filled up: the program still runs
    # (Named apart from the traced function: JAX's events then tell a process that traced
    # `name` from one that only loaded it.)
    return jit(_named(f"kept-{name}", lambda *arrays: exported.call(*arrays)))


MAX_KEPT = 2000  # kept programs per cache folder (each some 10 to 60 KB)


def _evict(folder: str) -> None:
    """Remove the least recently written kept programs beyond MAX_KEPT - 1."""
    kept = [os.path.join(folder, n) for n in os.listdir(folder) if n.startswith("trace-")]
    if len(kept) >= MAX_KEPT:
        kept.sort(key=lambda p: os.stat(p).st_mtime)
        for p in kept[:len(kept) - MAX_KEPT + 1]:
            os.unlink(p)
