"""A file's identity for keeping what was read of it: a kept reading is reused only while
the file is the same one, unchanged (no JAX: the command line's checks use it)."""

from __future__ import annotations

import os


def file_identity(path: str):
    """(absolute path, device, inode, size, modification time in ns) of `path`, or None if
    it cannot be examined."""
    try:
        info = os.stat(path)
    except (OSError, ValueError):
        return None
    return os.path.abspath(path), info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns
