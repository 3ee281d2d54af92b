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
- created private (mode 0700), since what is loaded from there runs as code: a folder or
  any file in it that another user owns, or that group or others can write, makes the
  cache unused (one line on stderr, the run goes on compiling), and an existing folder is
  never chmodded (a shared one keeps its mode); a folder with the sticky bit (as /tmp)
  may hold the private one;
- bounded (`JAXPHONG_CACHE_MAX_MB`, default 2048 MiB), the least recently used entries
  evicted first; a write that fails (a full disk) is one line on stderr, once, and leaves
  no part of an entry behind.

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
    there, see `jaxphong._compile.kept`), bytes (size on disk of all folders under root), enabled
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


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def _unsafe(st: os.stat_result, *, shared_ok: bool = False, mode_matters: bool = True) -> str | None:
    """Why a cache folder or file with this `stat` could hold code that another user
    wrote (its owner, or group or others able to write it), or None. `shared_ok`: a
    folder that anyone may write to but only an entry's owner may remove or rename from
    (the sticky bit, as /tmp) is safe to keep a private folder in. `mode_matters`: False
    for a file in a folder that no one else can enter (mode 0700), where a group-writable
    mode (a umask of 002) gives no one access."""
    uid = _uid()
    sticky = stat.S_ISDIR(st.st_mode) and st.st_mode & stat.S_ISVTX
    if shared_ok and sticky:
        return None
    if uid is not None and st.st_uid != uid:
        return f"belongs to another user (uid {st.st_uid})"
    if mode_matters and stat.S_IMODE(st.st_mode) & 0o022:
        return f"group or others can write it (mode {stat.S_IMODE(st.st_mode):04o}; chmod go-w fixes that)"
    return None


def _others_can_enter(folder: str) -> bool:
    return bool(stat.S_IMODE(os.stat(folder).st_mode) & 0o011)


def _private_dir(path: str, *, shared_ok: bool = False) -> None:
    """Create `path` (mode 0700, its parents as usual) if it is not there; refuse one that
    is there and unsafe (`_unsafe`). A folder that exists is never chmodded: it may be
    shared on purpose, and changing it would lock its other users out.

    Raises OSError naming what is wrong.
    """
    parent = os.path.dirname(path)
    if parent and not os.path.isdir(parent):
        os.makedirs(parent, exist_ok=True)
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    st = os.stat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise OSError(f"{path} is not a directory")
    why = _unsafe(st, shared_ok=shared_ok)
    if why:
        raise OSError(f"{path} {why}")
    if not os.access(path, os.W_OK | os.X_OK):
        raise OSError(f"{path} is not writable")


def _check_entries(folder: str) -> None:
    """Every entry of the cache folder must be a plain file (no link, no folder) of this
    user's that no one else can write: XLA's cached programs are code, and JAX runs what
    it loads from here. Raises OSError naming the first that is not."""
    mode_matters = _others_can_enter(folder)
    with os.scandir(folder) as entries:
        for entry in entries:
            st = entry.stat(follow_symlinks=False)
            if not stat.S_ISREG(st.st_mode):
                raise OSError(f"{entry.path} is not a plain file")
            why = _unsafe(st, mode_matters=mode_matters)
            if why:
                raise OSError(f"{entry.path} {why}")


def open_private(path: str):
    """`path` opened for reading if it is a plain file of this user's that no one else
    can write (checked on the open file, so that it cannot be swapped in between), else
    None. What jaxphong loads from the cache folder is read through this."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        safe = stat.S_ISREG(st.st_mode) and not _unsafe(st, mode_matters=_others_can_enter(os.path.dirname(path)))
    except OSError:
        safe = False
    if not safe:
        os.close(fd)
        return None
    return os.fdopen(fd, "rb")


# JAX writes an entry of its cache (`<key>-cache`) in place, then its last-use time
# (`<key>-atime`), both under a lock file; a write cut short (a full disk) leaves the
# first without the second, which JAX would then try to load, fail on, and never write again.
_ENTRY, _ATIME, _LOCK = "-cache", "-atime", ".lockfile"


def remove_partial_entries(folder: str) -> int:
    """Remove the entries of JAX's cache in `folder` that a cut-short write left (an entry
    without its last-use time), under JAX's own lock; returns how many."""
    import filelock

    removed = 0
    try:
        with filelock.FileLock(os.path.join(folder, _LOCK), timeout=10):
            names = set(os.listdir(folder))
            for name in names:
                if name.endswith(_ENTRY) and name[: -len(_ENTRY)] + _ATIME not in names:
                    try:
                        os.unlink(os.path.join(folder, name))
                        removed += 1
                    except OSError:
                        pass
    except (OSError, filelock.Timeout):
        pass
    return removed


_faults: set = set()


def write_failed(folder: str, error: str) -> None:
    """A program could not be written to the cache (a full disk, most often): one line on
    stderr, the first time in this process, and no part of an entry left behind. The run
    goes on: the program is compiled and runs as usual."""
    remove_partial_entries(folder)
    if "write" not in _faults:
        _faults.add("write")
        print(f"jaxphong: compilation cache: cannot write to {folder} ({error}); compiling as usual",
              file=sys.stderr)


_JAX_WRITE_ERROR = "Error writing persistent compilation cache entry"
_JAX_READ_ERROR = "Error reading persistent compilation cache entry"


def _route_jax_cache_warnings() -> None:
    """JAX reports a failed write or read of its cache as a two-line UserWarning; while
    jaxphong's cache is on, it is one line of jaxphong's instead (`write_failed`), and a
    damaged entry is compiled again without a word."""
    import warnings

    if getattr(warnings.showwarning, "_jaxphong", False):
        return
    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        folder = _state["path"]
        if folder and text.startswith(_JAX_WRITE_ERROR):
            write_failed(folder, text.rpartition(": ")[2] or text)
        elif folder and text.startswith(_JAX_READ_ERROR):
            pass  # a damaged entry (a crash mid-write): XLA compiles it again
        else:
            previous(message, category, filename, lineno, file, line)

    show._jaxphong = True
    warnings.showwarning = show
    # Every time, not once per message as by default: each failed write leaves a part of
    # an entry to remove (and two programs of one name give one message).
    for text in (_JAX_WRITE_ERROR, _JAX_READ_ERROR):
        warnings.filterwarnings("always", message=text, category=UserWarning)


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
        _private_dir(root, shared_ok=True)
        _private_dir(where)
        _check_entries(where)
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
    remove_partial_entries(where)
    _route_jax_cache_warnings()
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
