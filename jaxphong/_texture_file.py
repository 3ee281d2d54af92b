"""Texture image files: PNG (8 or 16 bit) and JPEG read into texels, and texels written as
16-bit PNG. A file format: the pipeline never imports it."""

from __future__ import annotations

import os

import numpy as np

from ._errors import TextureError
from ._limits import MAX_TEXTURE_SIDE
from ._file_identity import file_identity as _identity


# Texels read by `read_texels(..., keep=True)` (the command line's check, before JAX
# loads), each kept until the next read of the same unchanged file takes it.
_kept: dict = {}


def read_texels(path: str, where: str = "", keep: bool = False) -> np.ndarray:
    """`_read_texels` (see there), keeping the texels for the next read of the same
    unchanged file where `keep` is set: a file is decoded once."""
    key = _identity(path)
    if key in _kept:
        return _kept[key] if keep else _kept.pop(key)
    texels = _read_texels(path, where)
    if keep and key is not None and key == _identity(path):
        _kept[key] = texels
    return texels


def _read_texels(path: str, where: str = "") -> np.ndarray:
    """The texels (h, w, 4) float64 of a PNG (8 or 16 bit) or JPEG file: k / 255 or
    k / 65535, no colour conversion; grey is copied to RGB, a missing alpha is 1. Row 0 is
    the image's bottom row (t = 0), as glTexImage2D takes it.

    PNG files are decoded by pypng (Pillow cuts 16-bit colour to 8 bits); others by Pillow.

    Args:
        path: the image file.
        where: "file:line: " of the statement that named it, for messages.

    Raises:
        TextureError: one line naming the file (and `where`): missing, not an image this
            reads, or a side larger than 16384. The file's contents are never quoted.
    """
    prefix = f"{where}map {path}"
    if not os.path.isfile(path):
        raise TextureError(f"{prefix}: texture file not found" if not os.path.exists(path)
                           else f"{prefix}: is not a regular file")

    def too_large(width, height):
        if max(width, height) > MAX_TEXTURE_SIDE:
            raise TextureError(f"{prefix}: {width}x{height} texels, larger than {MAX_TEXTURE_SIDE} a side "
                               "(OpenGL's largest texture here)")

    try:
        with open(path, "rb") as fh:
            is_png = fh.read(8) == b"\x89PNG\r\n\x1a\n"
        if is_png:
            import png

            reader = png.Reader(filename=path)
            reader.preamble()
            too_large(reader.width, reader.height)
            width, height, rows, info = reader.asDirect()  # palettes expanded; tRNS made alpha
            scale = float(2 ** info["bitdepth"] - 1)
            values = np.vstack([np.asarray(row, np.float64) for row in rows]).reshape(
                height, width, info["planes"]) / scale
        else:
            from PIL import Image

            with Image.open(path) as im:
                too_large(*im.size)
                mode = "RGBA" if "A" in im.getbands() else "RGB"
                values = np.asarray(im.convert(mode), np.float64) / 255.0
    except TextureError:
        raise
    except Exception as e:  # the decoders raise many kinds; the message is one line
        raise TextureError(f"{prefix}: cannot read the texture image ({type(e).__name__})") from None
    if min(values.shape[:2]) < 1:
        raise TextureError(f"{prefix}: an image of no texels")
    c = values.shape[2]
    if c <= 2:  # grey (and alpha): luminance to RGB, as GL_LUMINANCE(_ALPHA) does
        values = np.concatenate([np.repeat(values[..., :1], 3, axis=2), values[..., 1:]], axis=2)
    if values.shape[2] == 3:
        values = np.concatenate([values, np.ones(values.shape[:2] + (1,))], axis=2)
    return np.ascontiguousarray(values[::-1])


def png_bytes(texels) -> bytes:
    """Texels (h, w, 4), row 0 at t = 0, as the bytes of a 16-bit RGBA PNG (values clipped
    to [0, 1] and rounded to k / 65535): `read_texels` reads it back to within 7.7e-6."""
    import io

    import png

    t = np.clip(np.asarray(texels, np.float64), 0.0, 1.0)[::-1]
    h, w = t.shape[:2]
    buf = io.BytesIO()
    png.Writer(w, h, bitdepth=16, greyscale=False, alpha=True).write(
        buf, np.round(t * 65535).astype(np.uint16).reshape(h, w * 4).tolist())
    return buf.getvalue()


def write_texels(path: str, texels) -> None:
    """Write texels (h, w, 4) as `png_bytes` does, atomically (a temporary file, then a
    rename)."""
    from ._io import atomic_write_bytes

    atomic_write_bytes(path, png_bytes(texels))
