"""A target's pixel slots: one per pixel of the image, so that a fit's programs depend
on the image size and never on how many pixels the object covers.

XLA compiles one program per input shape. A residual with one row per fitted pixel (or
per rung of a ladder of pixel counts) gives every new object or camera, covering another
number of pixels, a new shape, and the whole solver compiles again: 15-20 s at 256x256
on a CPU, against a fraction of a second to solve. Here a target has P = width x height
slots whatever it covers: the fitted pixels fill the first ones, in order, and the other
slots repeat the first fitted pixel with weight 0 (their residual and its derivatives are
exactly 0). Every slot is shaded.

Why not shade only the slots in use: cut into 16 chunks, a `lax.scan` over them with a
`lax.cond` that skips the chunks past the fitted pixels computes a fraction of the image,
but XLA's CPU backend runs code inside loops and conditionals about 2x slower a pixel
than the same code at the top of a program (measured: the residual and Jacobian of spot
at 256x256, phong, covering a third of the image, one core: 7.9 ms chunked and skipping,
7.7 ms for all 65,536 slots, 2.7 ms for its 21,371 pixels alone). Shading the whole
image costs the same and keeps every operation one vectorised array operation (as a GPU
wants it).

In gouraud shading the lit vertices are those the fitted pixels use, numbered afresh and
padded to the first of VERTEX_RUNGS x P that holds them: a property of the mesh's density
on screen, not of the pixel count (at 256x256 the shipped meshes use 0.01-0.03 P, the
bunny's 35,947 vertices 0.26 P).

With `buckets=False` a target has exactly its fitted pixels (and in gouraud shading the
vertices they use): the least work a step, a new compilation for each count.
"""

from __future__ import annotations

import numpy as np

# Vertices lit in gouraud shading, in units of the image's pixel count P (3 P: the most
# P pixels' triangles can have). A padded vertex costs what a real one does to light.
VERTEX_RUNGS = (1 / 16, 1 / 4, 1, 3)


def slots(real: np.ndarray, width: int, height: int, buckets: bool = True) -> np.ndarray:
    """The pixel slots (P,) int32 of a target whose fitted pixels are `real` (flat
    indices, in order): `real`, then `real[0]` again up to width x height; without
    buckets `real` alone."""
    n = int(width) * int(height) if buckets else real.size
    return np.concatenate([real, np.full(n - real.size, real[0], real.dtype)]).astype(np.int32)


def vertex_capacity(n_used: int, n_slots: int, buckets: bool = True) -> int:
    """How many vertices a gouraud target lights: the first rung of VERTEX_RUNGS x
    `n_slots` that holds `n_used`, or `n_used` itself without buckets."""
    if not buckets:
        return int(n_used)
    return next(c for c in (int(np.ceil(r * n_slots)) for r in VERTEX_RUNGS) if c >= n_used)
