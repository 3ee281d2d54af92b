"""Writing files so that a failure never leaves a half-written file behind."""

from __future__ import annotations

import os
import tempfile

import numpy as np


def _atomic(path, write) -> None:
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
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
