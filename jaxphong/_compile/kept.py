"""Traced programs kept on disk, so that a new process skips JAX's tracing.

The compilation cache (`enable_cache`) keeps XLA's work, but a new process still traces
each function to a jaxpr before it can look the compiled program up: about a second for
a fit. `kept_call` keeps the traced program (`trace-*.jaxexport`, with `jax.export`) in
the same cache folder: a later process deserialises it in milliseconds instead of
tracing, then lowers it and finds XLA's compiled code in the compilation cache.

What keys a kept program, so that a different computation can never be loaded in its
place: the function's name; the structure of its arguments (the pytree definition, with
the values of every static field and every non-array leaf); each array's shape, dtype and
weak type; JAX's float64 setting; the versions of jax, jaxlib, equinox and NumPy, which
jaxphong's own programs are traced with; what the caller passes as `key` (the versions of
any other library the kept function calls into: `fitting` passes optimistix's, lineax's
and optax's); and a hash of the source files of `jaxphong` and of the package that
defines the kept function, so that any edit of the code traces afresh. The file's name holds a hash of that key and its first line the whole
hash: a file whose line is another key's (renamed, or copied over another) is a miss,
removed and traced again. Files are read only if they are plain files of this user's
that no one else can write (`jaxphong._compile.cache.open_private`). Without an enabled
cache, `kept_call` is a plain `jp.filter_jit` call; with any traced argument (inside `jit`,
`grad`, `vmap`), the function itself, traced into the caller's program.

`kept_call` decides that for a caller of its own (fitting); the eager entry points of
the compile layer (`jaxphong._compile.eager`) have decided already and call `run`.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import re

import jax
import numpy as np

from .. import _io
from .._arrays import is_traced
from . import cache as _cache
from . import notice
from .jit import filter_jit, jit, options_key
from .versions import package_versions

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")


_memory: dict = {}  # in-process: signature -> the kept program, jitted
_plain: dict = {}
_failed: set = set()
_LAPACK = [f"lapack_{p}{op}_ffi" for p in "sdcz" for op in ("geqrf", "ormqr", "orgqr", "potrf", "getrf", "gesdd",
                                                                "syevd", "trsm")]


# What jaxphong's own programs are traced with; a caller's other libraries come as `key`.
_TRACED_WITH = ("jax", "jaxlib", "equinox", "numpy")
_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # jaxphong/


def _sources(folder: str):
    """(relative path, bytes) of every .py file under `folder`, in a fixed order."""
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(root, name)
                with open(path, "rb") as f:
                    yield os.path.relpath(path, folder), f.read()


@functools.cache
def _environment(package_dir: str) -> str:
    """Versions and the source hash of jaxphong and of `package_dir` (where the kept
    function is defined): what makes a kept program stale."""
    versions = [f"{name}={version or '?'}" for name, version in package_versions(_TRACED_WITH).items()]
    digest = hashlib.sha256()
    for folder in sorted({_PACKAGE, package_dir}):
        for name, text in _sources(folder):
            digest.update(name.encode() + b"\0" + text + b"\0")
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


def kept_call(name: str, fun, *args, key=(), what: str | None = None):
    """`fun(*args)` as one compiled program (compiled with `jp.jit`'s options), its
    traced form kept on disk while the compilation cache is enabled.

    `fun` must return a tuple of arrays. Arguments are pytrees; array leaves are the
    program's inputs, everything else (static fields, numbers, functions) is fixed in it.
    `key`: anything else the traced program depends on, by its `repr` (e.g. the versions
    of the libraries `fun` calls beyond JAX and equinox: `jp.package_versions(...)`); it
    keys the kept trace. `what`: what the line of `jp.announce_compilation` says is
    compiling (default `name`), e.g. "the fit for 256x256". Inside `jit`, `grad` or
    `vmap` (a traced argument) it is `tuple(fun(*args))`, compiled by the caller's trace
    (a program of its own there would be a nested jit, which may not carry XLA options).
    """
    if is_traced(args):
        return tuple(fun(*args))
    return run(name, fun, args, key=key, what=what)


def run(name: str, fun, args: tuple, *, key=(), what: str | None = None):
    """`kept_call(name, fun, *args, key=key)` for arguments known not to be traced.
    `what` says what is compiled in the first-compile notice (`notice`), e.g. "the
    renderer for 256x256 phong"."""
    leaves, treedef = jax.tree.flatten(args)
    folder = _cache._state["path"]
    if folder is None or name in _failed:
        if not notice.wanted():
            return _plain_call(name, fun, args)
        with notice.compiling(what or name, (name, treedef, tuple(_memory_key(x) for x in leaves),
                                             options_key())) as start:
            start()  # nothing is kept: a first call compiles
            return _plain_call(name, fun, args)
    arrays = [x for x in leaves if _is_array(x)]
    device = _device(arrays)
    signature = (name, treedef, tuple(_memory_key(x) for x in leaves), options_key(), repr(key), device)
    program = _memory.get(signature)
    if program is None:
        with notice.compiling(what or name, signature) as start:
            try:
                keys = tuple(_leaf_key(x) for x in leaves)
                program = _load_or_export(folder, name, fun, leaves, treedef, keys, key, on_miss=start, device=device)
                out = program(*arrays)
            except Exception:  # noqa: BLE001  (export or its first call refused something: trace as usual)
                _failed.add(name)
                return _plain_call(name, fun, args)
        _memory[signature] = program
        return out
    return program(*arrays)


def _device(arrays: list):
    """The one device a kept program runs on: that of the first input committed to a
    device, else JAX's default device; None where an input spans several devices (the
    program is then left to JAX's own placement).

    Why a device at all: JAX lowers a program for uncommitted inputs apart from the same
    program for committed ones, and their compiled code has different keys in the
    compilation cache. A fit's first step takes its start (uncommitted) where every later
    step takes the last step's output (committed, as a kept program's outputs are), so a
    new process would load each step program twice (0.3 to 1.5 s each for a vertex-colour
    fit). A program whose inputs are placed on one named device is one program."""
    for x in arrays:
        if isinstance(x, jax.Array) and x.committed:
            devices = x.devices()
            return next(iter(devices)) if len(devices) == 1 else None
    # This process's own devices: in a multi-process run jax.devices() begins with process
    # 0's, which no other process can run on.
    chosen = jax.config.jax_default_device
    if isinstance(chosen, str):
        return jax.local_devices(backend=chosen)[0]
    return chosen if chosen is not None else jax.local_devices()[0]


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _named(name: str, fun):
    """`fun` under the kept name, which JAX's compile logs and monitoring events then show
    (`JAX_LOG_COMPILES=1`: "Finished XLA compilation of jit(visibility)")."""
    fun.__name__ = fun.__qualname__ = name.replace("-", "_")
    return fun


def _plain_call(name, fun, args):
    if name not in _plain:
        _plain[name] = filter_jit(_named(name, lambda *a: tuple(fun(*a))))
    return _plain[name](*args)


def _trace_text(name, fun, treedef, keys, key) -> str:
    """What keys a kept trace (see the module's docstring)."""
    source = os.path.dirname(os.path.abspath(inspect.getfile(fun)))
    return repr((name, _ADDRESS.sub("", str(treedef)), keys, _environment(source), _ADDRESS.sub("", repr(key))))


_TRACE_MAGIC = b"jaxphong kept trace 2 "


def _read_trace(path: str, key: str):
    """The kept trace at `path` if it is there, safe to load and written for `key` (the
    hash on its first line), else None; a file for another key or damaged is removed."""
    fh = _cache.open_private(path)
    if fh is None:
        return None
    with fh:
        data = fh.read()
    head, _, body = data.partition(b"\n")
    if head != _TRACE_MAGIC + key.encode():
        _remove(path)
        return None
    try:
        return jax.export.deserialize(bytearray(body))
    except Exception:  # noqa: BLE001  (cut short, or from an incompatible JAX: export again)
        _remove(path)
        return None


def _load_or_export(folder, name, fun, leaves, treedef, keys, extra=(), on_miss=lambda: None, device=None):
    """The kept program for this key: loaded from `folder`, else traced, exported and
    written there (`on_miss()` called first: it will be compiled, too); its inputs placed
    on `device` where one is given (see `_device`)."""
    key = hashlib.sha256(_trace_text(name, fun, treedef, keys, extra).encode()).hexdigest()
    path = os.path.join(folder, f"trace-{name}-{key[:40]}.jaxexport")
    exported = _read_trace(path, key)
    if exported is None:
        on_miss()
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
            _io.atomic_write_bytes(path, _TRACE_MAGIC + key.encode() + b"\n" + serialized)
        except OSError as e:  # the folder went away or filled up: the program still runs
            _cache.write_failed(folder, e.strerror or str(e))
    # (Named apart from the traced function: JAX's events then tell a process that traced
    # `name` from one that only loaded it.)
    placed = {} if device is None else {"in_shardings": jax.sharding.SingleDeviceSharding(device)}
    return jit(_named(f"kept-{name}", lambda *arrays: exported.call(*arrays)), **placed)


MAX_KEPT = 2000  # kept programs per cache folder (each some 10 to 60 KB)


def _evict(folder: str) -> None:
    """Remove the least recently written kept programs beyond MAX_KEPT - 1."""
    kept = [os.path.join(folder, n) for n in os.listdir(folder) if n.startswith("trace-")]
    if len(kept) >= MAX_KEPT:
        kept.sort(key=lambda p: os.stat(p).st_mtime)
        for p in kept[:len(kept) - MAX_KEPT + 1]:
            os.unlink(p)
