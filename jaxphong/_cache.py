"""A persistent compilation cache: XLA's compiled programs kept on disk between processes.

Nearly all of the time a new process spends before its first image or fit is XLA
compiling (a fit of a 256x256 target: ~10 s of compilation for a ~0.1 s solve). JAX can
keep what it compiles on disk (`jax_compilation_cache_dir`); `enable_cache` turns that
on in a directory of jaxphong's own:

- `$JAXPHONG_CACHE_DIR`, else `$XDG_CACHE_HOME/jaxphong`, else `~/.cache/jaxphong`;
- inside it one folder per machine kind and JAX version (`jax-0.10.2-jaxlib-0.10.2-x86_64-
  <hash of the CPU's feature flags>`): XLA's CPU code is compiled for the features of the
  processor it runs on, so two machines sharing a home directory never load each other's
  programs, and a JAX upgrade never reads an older one's;
- created private (mode 0700), since JAX executes what it loads from there; a directory
  that anyone else can write to, or that belongs to another user, is not used;
- bounded (`JAXPHONG_CACHE_MAX_MB`, default 2048 MiB, for XLA's entries; jaxphong's own
  ready-to-load programs, `jaxphong._kept`, take at most a quarter of that more), the
  least recently used entries evicted first.

Importing jaxphong changes no JAX setting; the `jaxphong` command calls `enable_cache`
unless `--no-cache` is given or `JAXPHONG_CACHE=off` is set. Library users call
`jaxphong.enable_cache()` once, before their first compilation.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import stat
import sys
from dataclasses import dataclass

DEFAULT_MAX_MB = 2048


@dataclass(frozen=True)
class CacheInfo:
    """Where the cache is and what it holds.

    Fields: root (the jaxphong cache directory), path (this machine's and JAX version's
    folder inside it), entries (compiled programs in `path`), kept (traced programs kept
    there, see `jaxphong._kept`), bytes (size on disk of all folders under root), enabled
    (whether this process uses it), reason (why not, when not).
    """

    root: str
    path: str
    entries: int
    kept: int
    bytes: int
    enabled: bool
    reason: str = ""


_state = {"path": None, "reason": "not enabled (call jaxphong.enable_cache())"}


def cache_root() -> str:
    """The jaxphong cache directory: $JAXPHONG_CACHE_DIR, $XDG_CACHE_HOME/jaxphong or ~/.cache/jaxphong."""
    explicit = os.environ.get("JAXPHONG_CACHE_DIR")
    if explicit:
        return os.path.abspath(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.abspath(os.path.join(base, "jaxphong"))


def _cpu_features() -> str:
    """The processor's feature flags (x86 `flags`, Arm `Features`), as one string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    return " ".join(sorted(value.split()))
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_key() -> str:
    """The folder name that keeps programs of different machines and JAX versions apart."""
    import jax
    import jaxlib

    features = hashlib.sha256(_cpu_features().encode()).hexdigest()[:12]
    return f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}-{platform.machine()}-{features}"


def _private_dir(path: str) -> None:
    """Create `path` (and parents) so that only this user can read or write it.

    Raises OSError naming what is wrong when it cannot be made private.
    """
    os.makedirs(path, mode=0o700, exist_ok=True)
    st = os.stat(path)
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise OSError(f"{path} belongs to another user")
    if stat.S_IMODE(st.st_mode) & 0o077:
        os.chmod(path, 0o700)
    if not os.access(path, os.W_OK | os.X_OK):
        raise OSError(f"{path} is not writable")


def _max_bytes() -> int:
    text = os.environ.get("JAXPHONG_CACHE_MAX_MB", str(DEFAULT_MAX_MB))
    try:
        mb = float(text)
    except ValueError:
        mb = -1.0
    if not mb > 0:
        raise ValueError(f"JAXPHONG_CACHE_MAX_MB must be a positive number of MiB, got {text!r}")
    return int(mb * 2**20)


def disabled_by_environment() -> bool:
    """Whether JAXPHONG_CACHE is set to off (also 0, false, no)."""
    return os.environ.get("JAXPHONG_CACHE", "").strip().lower() in ("off", "0", "false", "no")


def enable_cache(path: str | None = None, *, quiet: bool = False) -> bool:
    """Keep XLA's compiled programs on disk, so that later processes skip compiling them.

    Args:
        path: the cache directory (default `cache_root()`); a folder per machine kind and
            JAX version is made inside it.
        quiet: do not print the one-line notice when the cache cannot be used.

    Returns:
        True if the cache is in use. When the directory cannot be created or made private
        (read-only, another user's), prints one line on stderr and returns False; nothing
        else changes and the process goes on compiling as usual.

    This sets JAX's global `jax_compilation_cache_dir` (and the size bound, and caches
    every compilation however short, since a new process pays for each); call it once,
    early. It has no effect on programs already compiled in this process.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    root = os.path.abspath(path) if path else cache_root()
    try:
        max_bytes = _max_bytes()
        where = os.path.join(root, machine_key())
        _private_dir(root)
        _private_dir(where)
    except (OSError, ValueError) as e:
        _state.update(path=None, reason=str(e))
        if not quiet:
            print(f"jaxphong: compilation cache not used ({e}); compiling as usual", file=sys.stderr)
        return False
    jax.config.update("jax_compilation_cache_dir", where)
    jax.config.update("jax_compilation_cache_max_size", max_bytes)
    # A new process pays for every compilation, the many small ones too.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    compilation_cache.reset_cache()  # JAX reads the settings at its first use of the cache
    _state.update(path=where, reason="")
    return True


def _count(path: str, test) -> int:
    try:
        return sum(1 for name in os.listdir(path) if test(name))
    except OSError:
        return 0


def _size(root: str) -> int:
    total = 0
    for folder, _, files in os.walk(root):
        for name in files:
            try:
                total += os.lstat(os.path.join(folder, name)).st_size
            except OSError:
                pass
    return total


def cache_info(path: str | None = None) -> CacheInfo:
    """Location, entry count and size of the cache (whether or not this process uses it)."""
    root = os.path.abspath(path) if path else cache_root()
    where = _state["path"] or os.path.join(root, machine_key())
    return CacheInfo(root=root, path=where, entries=_count(where, lambda n: n.endswith("-cache")),
                     kept=_count(where, lambda n: n.startswith("trace-")), bytes=_size(root),
                     enabled=_state["path"] is not None, reason=_state["reason"])


def clear_cache(path: str | None = None) -> int:
    """Remove every compiled program under the cache directory; returns the bytes freed.

    Only the folders jaxphong made (`jax-*`) are removed, so a cache directory pointed at
    a folder holding other files loses none of them.
    """
    root = os.path.abspath(path) if path else cache_root()
    freed = 0
    if not os.path.isdir(root):
        return 0
    for name in os.listdir(root):
        folder = os.path.join(root, name)
        if name.startswith("jax-") and os.path.isdir(folder) and not os.path.islink(folder):
            freed += _size(folder)
            shutil.rmtree(folder)
    return freed
