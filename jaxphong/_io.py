"""Writing files so that a failure never leaves a half-written file behind."""

from __future__ import annotations

import os
import tempfile

import numpy as np

from ._errors import OutputError as OutputError


def _umask_mode() -> int:
    """The permissions a new file gets from open(): 0666 less the umask. A file replaced
    gets them too (not the old file's), as a new file would: what the umask says is what
    an output gets."""
    umask = os.umask(0)  # reading the umask means setting it; put it straight back
    os.umask(umask)
    return 0o666 & ~umask


def _atomic(path, write) -> None:
    """Write `path` through a temporary file beside it, renamed over it when complete: a
    failure (or Ctrl-C) leaves the old file, or none, never a part of the new one."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path}: is a directory")
    directory = os.path.dirname(os.path.abspath(path))
    mode = _umask_mode()
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=directory)
    except OSError as e:
        raise OutputError(f"{path}: cannot write ({e.strerror or e})") from None
    try:
        os.fchmod(fd, mode)  # mkstemp makes it 0600 whatever the umask
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            raise OutputError(f"{path}: cannot write ({e.strerror or e}); the file is as it was") from None
        raise


def atomic_write_text(path, text: str) -> None:
    _atomic(path, lambda fh: fh.write(text.encode("utf-8")))


def atomic_write_bytes(path, data: bytes) -> None:
    _atomic(path, lambda fh: fh.write(data))


def write_image(path, image) -> None:
    """Write an (H, W, 3|4) float image in [0, 1]: 8-bit PNG, or float32 .npy for `.npy`."""
    import imageio.v3 as iio

    image = np.asarray(image, dtype=np.float32)
    path = os.fspath(path)
    if path.lower().endswith(".npy"):
        _atomic(path, lambda fh: np.save(fh, image))
        return
    if not path.lower().endswith(".png"):
        raise ValueError(f"{path}: output must end in .png or .npy")
    data = np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
    _atomic(path, lambda fh: fh.write(iio.imwrite("<bytes>", data, extension=".png")))
