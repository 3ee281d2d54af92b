"""Texture maps as fixed-function OpenGL samples them: the `Texture` pytree, bilinear
sampling (GL_LINEAR, no mipmaps) with GL_REPEAT or GL_CLAMP_TO_EDGE, and reading an image
file into one.

The state reproduced is glTexImage2D of float texels (GL_RGBA32F), GL_TEXTURE_MIN_FILTER
and GL_TEXTURE_MAG_FILTER GL_LINEAR: at texture coordinates (s, t) the texel space point
is x = s * width - 0.5, y = t * height - 0.5 (texel centres at half-integers of s * width),
and the four texels around it are weighted bilinearly. Row 0 of the texels is t = 0, the
first row glTexImage2D takes: the bottom row of an image file (whose row 0 is its top).
"""

from __future__ import annotations

import os

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, is_traced

WRAPS = ("repeat", "clamp")
MAX_TEXTURE_SIDE = 16384  # llvmpipe's GL_MAX_TEXTURE_SIZE


class TextureError(ValueError):
    """An image file that cannot be used as a texture map (missing, unreadable, too large);
    the message names the file, and the material file and line that named it."""


class Texture(eqx.Module):
    """One texture map, as glTexImage2D holds it.

    Fields:
        texels: (h, w, 4) float RGBA, the values the texture holds (an 8-bit file's k / 255,
            a 16-bit one's k / 65535, no colour conversion). Row 0 is t = 0, the bottom of
            the picture; column 0 is s = 0. Differentiable.
        wrap: static "repeat" (GL_REPEAT, the default) or "clamp" (GL_CLAMP_TO_EDGE, an
            MTL's `-clamp on`).

    Raises ValueError for a wrong shape, a side outside [1, 16384], an unknown wrap, or
    (when concrete) a texel that is not finite.
    """

    texels: Float[Array, "h w 4"]
    wrap: str = eqx.field(static=True, default="repeat")

    def __init__(self, texels, wrap: str = "repeat"):
        if wrap not in WRAPS:
            raise ValueError(f"Texture wrap must be one of {WRAPS}, got {wrap!r}")
        texels = as_float(texels)
        if texels.ndim == 3 and texels.shape[2] == 3:  # RGB: opaque, as glTexImage2D(GL_RGB)
            texels = jnp.concatenate([texels, jnp.ones(texels.shape[:2] + (1,), texels.dtype)], axis=2)
        if texels.ndim != 3 or texels.shape[2] != 4:
            raise ValueError(f"Texture texels must have shape (h, w, 4) or (h, w, 3), got {texels.shape}")
        if not all(1 <= n <= MAX_TEXTURE_SIDE for n in texels.shape[:2]):
            raise ValueError(f"Texture sides must be in [1, {MAX_TEXTURE_SIDE}], got {texels.shape[:2]}")
        if not is_traced(texels) and not bool(np.all(np.isfinite(np.asarray(texels)))):
            raise ValueError("Texture texels must be finite")
        self.texels = texels
        self.wrap = wrap


def _axis(coord, size: int, wrap: str):
    """Texel indices (i0, i1) and the weight of i1 along one axis of `size` texels, for
    texture coordinates `coord` (N,).

    The coordinate is wrapped (repeat) or clipped to [-1, size] (clamp) in float before
    the floor, so that no coordinate however large makes an index that overflows int32;
    neither changes which texels are read or their weights (a multiple of `size` is taken
    off, or every index beyond is clamped to the edge anyway)."""
    x = coord * size - 0.5
    if wrap == "repeat":
        x = x - size * jnp.floor(x / size)
        i0 = jnp.floor(x)
        a = x - i0
        i0 = i0.astype(jnp.int32) % size  # (x may round up to `size` itself)
        return i0, (i0 + 1) % size, a
    x = jnp.clip(x, -1.0, float(size))
    i0 = jnp.floor(x)
    a = x - i0
    i0 = i0.astype(jnp.int32)
    return jnp.clip(i0, 0, size - 1), jnp.clip(i0 + 1, 0, size - 1), a


def sample(texture: Texture, uv: Float[Array, "N 2"]) -> Float[Array, "N 4"]:
    """Bilinear (GL_LINEAR) samples of `texture` at texture coordinates `uv` (N, 2) = (s, t).

    Each sample reads four texels (a gather): its gradient with respect to the texels is a
    scatter-add of four weights per sample, (N, 4) values, never (N, h * w). The gradient
    with respect to `uv` is that of the bilinear weights (zero along a clamped edge).
    """
    texels = texture.texels
    h, w = texels.shape[:2]
    uv = jnp.asarray(uv, texels.dtype)
    i0, i1, a = _axis(uv[:, 0], w, texture.wrap)
    j0, j1, b = _axis(uv[:, 1], h, texture.wrap)
    a, b = a[:, None], b[:, None]
    flat = texels.reshape(h * w, 4)
    at = lambda j, i: flat[j * w + i]
    return ((1 - a) * (1 - b) * at(j0, i0) + a * (1 - b) * at(j0, i1)
            + (1 - a) * b * at(j1, i0) + a * b * at(j1, i1))


# --- Reading image files ------------------------------------------------------------------

def read_texels(path: str, where: str = "") -> np.ndarray:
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
