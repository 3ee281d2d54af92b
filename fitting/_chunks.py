"""A target's pixels in a fixed number of chunks, so that a fit's programs depend on the
image size and never on how many pixels the object covers.

XLA compiles one program per input shape. A residual with one row per fitted pixel (or
per rung of a ladder of pixel counts) gives every new object or camera, covering another
number of pixels, a new shape, and the whole solver compiles again: 15-20 s at 256x256
on a CPU, against a fraction of a second to solve. Here a target's residual always has
the same shape for one image size:

- the P = width x height pixel slots are cut into CHUNKS chunks of C = ceil(P / CHUNKS);
  the fitted pixels fill the first slots, in order, and the other slots repeat the first
  fitted pixel with weight 0 (their residual and its derivatives are exactly 0);
- the residual is a `lax.scan` over the chunks that shades a chunk only when it holds a
  fitted pixel (`lax.cond` of the chunk's index against `active`, the number of chunks
  in use, a traced value): a step costs the chunks in use, at most one chunk (P / 16)
  more than the pixels themselves;
- in gouraud shading each chunk carries its own vertices, those its pixels use, numbered
  afresh and padded to C: lit per chunk, a vertex shared by two chunks is lit in both (on
  a mesh denser than the image's pixels, where some chunk's pixels use more than C
  vertices, to 3 C, the most C pixels can use).

With `buckets=False` a target is one chunk of exactly its fitted pixels (and, in gouraud
shading, the vertices they use): the least work a step, a new compilation for each count.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

# Chunks per target. More would waste less of the last chunk in use and run more, smaller
# pieces: at 256x256 (phong, spot covering a third of the image) a step's residual and
# Jacobian took about as long in 16 chunks as the pixels alone padded to a rung of the
# old ladder, and 4x less than shading the whole image.
CHUNKS = 16


def layout(n_fitted: int, width: int, height: int, buckets: bool = True) -> tuple[int, int]:
    """(chunks K, pixels a chunk C) for a target of `n_fitted` pixels in a width x height
    image: (CHUNKS, ceil(width * height / CHUNKS)), or (1, n_fitted) without buckets."""
    if not buckets:
        return 1, int(n_fitted)
    return CHUNKS, max(-(-int(width) * int(height) // CHUNKS), 1)


def slots(real: np.ndarray, chunks: int, size: int) -> np.ndarray:
    """The (K * C,) pixel slots: the fitted pixels `real`, then the first of them again."""
    return np.concatenate([real, np.full(chunks * size - real.size, real[0], real.dtype)]).astype(np.int32)


def chunked(surface_arrays: dict, chunks: int, size: int, shading: str, exact: bool) -> dict:
    """A `Surface`'s arrays at the K * C slots, cut into chunks (host numpy).

    Args:
        surface_arrays: "points", "normals" ((K C, 3), or in gouraud shading (V, 3) at the
            mesh's vertices), "pixel_vertices" (K C, 1, 3) int, "pixel_weights"
            (K C, 1, 3), "front_facing" and "coverage" (K C, 1), "material_index"
            ((K C,) or (V,), or None): what `jaxphong.surface_at` returns at the slots.
        chunks, size: K and C (`layout`).
        shading: "flat", "gouraud" or "phong".
        exact: no padding of the vertices (gouraud; a single chunk, `buckets=False`).

    Returns:
        The same keys, each with a leading K axis: per-pixel arrays (K, C, ...); in gouraud
        shading points, normals and material_index per chunk vertex (K, Vc, ...) with
        pixel_vertices numbered within the chunk.
    """
    a = surface_arrays
    cut = lambda x: None if x is None else x.reshape((chunks, size) + x.shape[1:])
    per_pixel = {k: cut(a[k]) for k in ("pixel_vertices", "pixel_weights", "front_facing", "coverage")}
    if shading != "gouraud":
        return {"points": cut(a["points"]), "normals": cut(a["normals"]),
                "material_index": cut(a["material_index"]), **per_pixel}
    corners = per_pixel["pixel_vertices"].reshape(chunks, -1)
    n_vertices = a["points"].shape[0]
    used = []
    for k in range(chunks):
        # The vertices the chunk's pixels use, by marking (linear in the pixels).
        seen = np.zeros(n_vertices, bool)
        seen[corners[k]] = True
        used.append(np.flatnonzero(seen))
    most = max(u.size for u in used)
    capacity = most if exact else (size if most <= size else 3 * size)
    keep = np.stack([np.concatenate([u, np.full(capacity - u.size, u[0])]) for u in used])
    local = np.empty_like(corners)
    for k, u in enumerate(used):
        number = np.zeros(n_vertices, np.int32)
        number[u] = np.arange(u.size, dtype=np.int32)
        local[k] = number[corners[k]]
    index = a["material_index"]
    return {"points": a["points"][keep], "normals": a["normals"][keep],
            "material_index": None if index is None else index[keep],
            **per_pixel, "pixel_vertices": local.reshape(per_pixel["pixel_vertices"].shape)}


def residuals(shade_both: Callable, surface: jp.Surface, colour, weight, active,
              residual: Callable) -> jax.Array:
    """A target's residual, chunk by chunk, flat (K * C * 3,).

    Args:
        shade_both: `Surface` of one chunk -> (clamped, unclamped) (C, 1, 4) images
            (`jaxphong.shade_scene_both` with the scene's shading state).
        surface: the chunked `Surface` (`chunked`'s arrays, a leading K axis; `view` as is).
        colour: (K, C, 1, 3) target colours; weight: (K, C, 1) weights.
        active: () int, the number of chunks holding fitted pixels (the first ones).
        residual: (clamped, unclamped, colour, weight) of a chunk -> its (C, 1, 3) residual.

    Chunks from `active` on are not shaded: their residual is 0, as their weights are.
    """
    fields = (surface.points, surface.normals, surface.pixel_vertices, surface.pixel_weights,
              surface.front_facing, surface.coverage, surface.material_index)

    def one(arrays, c, w):
        points, normals, vertices, weights, front, covered, index = arrays
        chunk = jp.Surface(points, normals, vertices, weights, front, covered, surface.view, surface.shading, index)
        clamped, unclamped = shade_both(chunk)
        return residual(clamped[..., :3], unclamped[..., :3], c, w)

    if colour.shape[0] == 1:  # one chunk (no buckets): nothing to skip
        return one(jax.tree.map(lambda x: x[0], fields), colour[0], weight[0]).ravel()

    def body(carry, xs):
        k, arrays, c, w = xs
        r = jax.lax.cond(k < active, lambda: one(arrays, c, w), lambda: jnp.zeros(c.shape, c.dtype))
        return carry, r

    chunks = colour.shape[0]
    return jax.lax.scan(body, None, (jnp.arange(chunks), fields, colour, weight))[1].ravel()


def batch_limits(arrays) -> list | None:
    """For a batch of problems' arrays (each leaf with a leading batch axis): each target's
    `active` as the largest over the batch, one unbatched () value per target.

    Under `jax.vmap` a `lax.cond` whose predicate is batched becomes a select that shades
    every chunk of every row; compared against an unbatched count (`with_limits`), the
    chunks in use by no row are skipped for all of them. A row's chunks past its own count
    have weight 0, so shading them changes none of its values."""
    return [jnp.max(t.active) for t in arrays.targets]


def with_limits(problem_arrays, limits: list | None):
    """`problem_arrays` with each target's `active` set to `limits` (see `batch_limits`)."""
    if limits is None:
        return problem_arrays
    import equinox as eqx
    return eqx.tree_at(lambda p: [t.active for t in p.targets], problem_arrays, limits)
