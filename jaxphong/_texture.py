"""Texture maps as fixed-function OpenGL samples them: the `Texture` pytree, bilinear
sampling (GL_LINEAR, no mipmaps) with GL_REPEAT or GL_CLAMP_TO_EDGE (image files are
read and written by `_texture_file`).

The state reproduced is glTexImage2D of float texels (GL_RGBA32F), GL_TEXTURE_MIN_FILTER
and GL_TEXTURE_MAG_FILTER GL_LINEAR: at texture coordinates (s, t) the texel space point
is x = s * width - 0.5, y = t * height - 0.5 (texel centres at half-integers of s * width),
and the four texels around it are weighted bilinearly. Row 0 of the texels is t = 0, the
first row glTexImage2D takes: the bottom row of an image file (whose row 0 is its top).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, is_traced
from ._errors import TextureError as TextureError  # (with no JAX: maps are read before it loads)
from ._limits import MAX_TEXTURE_SIDE as MAX_TEXTURE_SIDE

WRAPS = ("repeat", "clamp")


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


def texel_taps(shape: tuple, wrap: str, uv: Float[Array, "N 2"]):
    """The four texels bilinear sampling reads at each of `uv` (N, 2) = (s, t), and their
    weights, for a texture of `shape` (h, w) and `wrap`: ((N, 4) int32 flat indices
    row * w + column, (N, 4) weights that sum to 1), in the order `sample` sums them.

    What a fit needs to know which texels each pixel sees (its coverage, and the diagonal
    of J^T J) without forming anything of size pixels x texels."""
    h, w = int(shape[0]), int(shape[1])
    i0, i1, a = _axis(uv[:, 0], w, wrap)
    j0, j1, b = _axis(uv[:, 1], h, wrap)
    index = jnp.stack([j0 * w + i0, j0 * w + i1, j1 * w + i0, j1 * w + i1], axis=1)
    weight = jnp.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], axis=1)
    return index, weight


def sample(texture: Texture, uv: Float[Array, "N 2"]) -> Float[Array, "N 4"]:
    """Bilinear (GL_LINEAR) samples of `texture` at texture coordinates `uv` (N, 2) = (s, t).

    Each sample reads four texels (a gather): its gradient with respect to the texels is a
    scatter-add of four weights per sample, (N, 4) values, never (N, h * w). The gradient
    with respect to `uv` is that of the bilinear weights (zero along a clamped edge).
    """
    texels = texture.texels
    h, w = texels.shape[:2]
    uv = jnp.asarray(uv, texels.dtype)
    index, weight = texel_taps((h, w), texture.wrap, uv)
    flat = texels.reshape(h * w, 4)
    return sum(weight[:, k:k + 1] * flat[index[:, k]] for k in range(4))
