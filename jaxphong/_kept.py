"""Programs kept on disk, so that a new process skips JAX's tracing, lowering and compiling.

The compilation cache (`enable_cache`) keeps XLA's work, but a new process still traces
each function to a jaxpr and lowers it to StableHLO before it can look the compiled
program up: about a second for a fit. `kept_call` keeps two more things in the same
cache folder:

- the traced program (`trace-*.jaxexport`, with `jax.export`): a later process
  deserialises it in milliseconds instead of tracing, then lowers it and finds XLA's
  compiled code in the compilation cache;
- the compiled program itself (`program-*.xla`, with
  `jax.experimental.serialize_executable`), when its inputs are on the default device, a
  CPU, in a single process: a
  later process loads it directly and skips lowering and the cache lookup too (0.85 ->
  0.39 s for a 256x256 render's visibility program; lowering a kept trace also loads
  SciPy's LAPACK, 0.2 s, which a render does not need). These are bounded to a quarter of
  `JAXPHONG_CACHE_MAX_MB`, the least recently used removed first. Only programs XLA
  compiled in this process are written; a file that fails to load or to run is removed,
  and the traced program used.

What keys a kept program, so that a different computation can never be loaded in its
place: the function's name; the structure of its arguments (the pytree definition, with
the values of every static field and every non-array leaf); each array's shape, dtype and
weak type; JAX's float64 setting; the versions of jax, jaxlib, equinox, lineax, optimistix
and optax; and a hash of the source files of `jaxphong` and of the package that defines
the kept function (`fitting`, for the solver's programs), so that any edit of
the code traces afresh. A compiled program's key adds what XLA compiles it with: the
compiler options (`jp.compiled_with`), `XLA_FLAGS`, and the device's platform and kind
(the folder is already one per machine kind and JAX version). Without an enabled cache,
or with any traced argument (inside `jit`, `grad`, `vmap`), `kept_call` is a plain
`jp.filter_jit` call.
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


class _Programs(dict):
    """In-process: signature -> compiled callable. It holds compiled programs (and their
    memory mappings) alive, so `jax.clear_caches()` empties it too, as it does JAX's own."""

    # JAX's registry holds it by weak reference, by identity (a dict is unhashable).
    __hash__ = object.__hash__
    __eq__ = object.__eq__

    def cache_clear(self):
        self.clear()

    def cache_info(self):
        return f"{len(self)} programs"

    def cache_keys(self):
        return list(self)


_memory = _Programs()
try:  # JAX's registry of caches that `jax.clear_caches` clears (not public API: optional)
    from jax._src.util import register_cache as _register_cache
    _register_cache(_memory, "jaxphong._kept programs")
except Exception:  # noqa: BLE001
    pass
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
    """An input of the program (a `jax.ShapeDtypeStruct` stands for one)."""
    return isinstance(x, (jax.Array, np.ndarray, np.generic, jax.ShapeDtypeStruct))


def _spec(x) -> jax.ShapeDtypeStruct:
    """An array input's shape, dtype and weak type (what a program is traced for)."""
    return jax.ShapeDtypeStruct(np.shape(x), x.dtype, weak_type=bool(getattr(x, "weak_type", False)))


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
    traced and compiled forms kept on disk while the compilation cache is enabled.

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
            compiled, out = _load(folder, name, fun, leaves, treedef, arrays)
        except Exception:  # export or its first call refused something: trace as usual
            _failed.add(name)
            return _plain_call(name, fun, args)
        _memory[signature] = compiled
        return out
    return compiled(*arrays)


def _load(folder, name, fun, leaves, treedef, arrays):
    """The kept program for these arguments and its first result: compiled and loaded from
    disk if it is there, else from its kept (or new) trace, compiled and written for the
    next process."""
    keys = tuple(_leaf_key(x) for x in leaves)
    text = _trace_text(name, fun, treedef, keys)
    device = _one_default_device(arrays)
    if device is None:  # placed elsewhere: JAX's jit places the program with them
        jitted = _load_or_export(folder, name, fun, leaves, treedef, keys, text)
        return jitted, jitted(*arrays)
    path = _program_path(folder, name, text, device)
    loaded = _read_program(path, len(arrays))
    if loaded is not None:
        # (The fallback needs the arrays' shapes and types, not the arrays: holding those
        # would keep the first call's inputs, a fit's targets, alive with the program.)
        shapes = [_spec(x) if _is_array(x) else x for x in leaves]
        program = _OnDefaultDevice(loaded, lambda: _load_or_export(folder, name, fun, shapes, treedef, keys, text))
        try:
            # Waited for once: a program that fails to run (its file damaged in a way
            # loading did not notice) fails here, not later in the caller's hands.
            return program, jax.block_until_ready(program(*arrays))
        except Exception:  # noqa: BLE001
            _remove(path)
    jitted = _load_or_export(folder, name, fun, leaves, treedef, keys, text)
    lowered = jitted.lower(*arrays)
    hits = _cache_hits()
    compiled = lowered.compile()
    # Written only when XLA compiled it here: an executable JAX loaded from its own cache
    # serialises without the code of its kernels ("Function iota.6_kernel not found" in
    # the process that loads that).
    if _cache_hits() == hits:
        _write_program(folder, path, compiled, len(arrays), custom_calls="custom_call" in lowered.as_text())
    return _OnDefaultDevice(compiled, lambda: jitted), compiled(*arrays)


_hits: list = []  # XLA programs loaded from JAX's compilation cache in this process, once counted


def _cache_hits() -> int:
    """How many programs JAX has loaded from its compilation cache since the first call
    (its monitoring events; the listener is added then, not at import)."""
    if not _hits:
        _hits.append(0)

        def count(event, **_):
            if event == "/jax/compilation_cache/cache_hits":
                _hits[0] += 1
        jax.monitoring.register_event_listener(count)
    return _hits[0]


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


class _OnDefaultDevice:
    """A program compiled for the default device; called with inputs committed to another
    device (which it refuses, ValueError, before running), the jitted program instead."""

    def __init__(self, compiled, jitted):
        self.compiled, self._jitted, self._elsewhere = compiled, jitted, None

    def __call__(self, *arrays):
        try:
            return self.compiled(*arrays)
        except ValueError:
            if self._elsewhere is None:
                self._elsewhere = self._jitted()
            return self._elsewhere(*arrays)


def _one_default_device(arrays):
    """The default device, when it is a CPU, this is the only process (a program loaded
    in one of several `jax.distributed` processes would wait for the others) and no input
    is committed to another device; else None."""
    if jax.process_count() != 1:
        return None
    device = jax.local_devices()[0]
    if device.platform != "cpu":  # (the only platform these were tested on)
        return None
    for x in arrays:
        if isinstance(x, jax.Array) and x.devices() != {device}:
            return None
    return device


_PROGRAM_MAGIC = b"jaxphong compiled program 3\n"


def _program_path(folder, name, text, device) -> str:
    compiled_as = repr((text, options_key(), os.environ.get("XLA_FLAGS", ""), device.platform,
                        device.device_kind, device.client.platform_version))
    return os.path.join(folder, f"program-{name}-{hashlib.sha256(compiled_as.encode()).hexdigest()[:40]}.xla")


def _trees(n_in: int, n_out: int):
    """The argument and result trees of a kept program: n_in arrays in, a tuple out."""
    return jax.tree.structure((tuple(range(n_in)), {})), jax.tree.structure(tuple(range(n_out)))


def _read_program(path: str, n_in: int):
    """The compiled program at `path`, loaded, or None (absent; or damaged, then removed)."""
    from jax.experimental import serialize_executable

    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return None
    try:
        head, fields, body = data.split(b"\n", 2)
        if head + b"\n" != _PROGRAM_MAGIC:
            raise ValueError("another format")
        n_out, custom_calls = (int(x) for x in fields.split())
        if custom_calls:
            # A program with custom calls (the solver step's LAPACK QR) needs their
            # handlers set up, which lowering does and loading a compiled program does not:
            # without it, a crash. This is what `jax.export` runs before such a program.
            from jax._src.export import _export
            _export._ensure_backends_initialized(("cpu",))
        compiled = serialize_executable.deserialize_and_load(body, *_trees(n_in, n_out),
                                                             execution_devices=jax.local_devices()[:1])
        os.utime(path)  # recently used: evicted last
        return compiled
    except Exception:  # noqa: BLE001  (cut short, another format: removed, compiled again)
        _remove(path)
        return None


def _write_program(folder: str, path: str, compiled, n_in: int, *, custom_calls: bool) -> None:
    from jax.experimental import serialize_executable

    try:
        body, in_tree, out_tree = serialize_executable.serialize(compiled)
        if (in_tree, out_tree) != _trees(n_in, out_tree.num_leaves):
            return
        _evict_programs(folder, len(body))
        fields = f"{out_tree.num_leaves} {int(custom_calls)}\n".encode()
        atomic_write_bytes(path, _PROGRAM_MAGIC + fields + body)
    except Exception:  # noqa: BLE001  (not serialisable, folder gone or full: it still runs)
        pass


def _evict_programs(folder: str, incoming: int) -> None:
    """Remove the least recently used compiled programs until `incoming` more bytes fit in
    a quarter of the cache's size bound."""
    budget = _cache._max_bytes() // 4
    found = []
    for n in os.listdir(folder):
        if n.startswith("program-"):
            try:
                st = os.stat(os.path.join(folder, n))
            except OSError:
                continue
            found.append((st.st_mtime, st.st_size, os.path.join(folder, n)))
    total = sum(size for _, size, _ in found) + incoming
    for _, size, p in sorted(found):
        if total <= budget:
            break
        _remove(p)
        total -= size


def _named(name: str, fun):
    """`fun` under the kept name, which JAX's compile logs and monitoring events then show
    (`JAX_LOG_COMPILES=1`: "Finished XLA compilation of jit(visibility)")."""
    fun.__name__ = fun.__qualname__ = name.replace("-", "_")
    return fun


def _plain_call(name, fun, args):
    if name not in _plain:
        _plain[name] = filter_jit(_named(name, lambda *a: tuple(fun(*a))))
    return _plain[name](*args)


def _trace_text(name, fun, treedef, keys) -> str:
    """What keys a kept trace (see the module's docstring)."""
    source = os.path.dirname(os.path.abspath(inspect.getfile(fun)))
    return repr((name, _ADDRESS.sub("", str(treedef)), keys, _environment(source)))


def _load_or_export(folder, name, fun, leaves, treedef, keys, text=None):
    text = text or _trace_text(name, fun, treedef, keys)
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
        specs = [_spec(x) for x, a in zip(leaves, is_array) if a]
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
