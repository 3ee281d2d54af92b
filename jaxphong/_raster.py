"""Rasterisation: mesh + camera -> `Fragments`, with no lighting model in sight.

What OpenGL (Mesa's llvmpipe) does, reproduced:
- triangles are clipped against the near plane in clip space (a triangle becomes at most
  two); the far plane is applied per fragment (depth must be < 1, GL_LESS against a depth
  buffer cleared to 1), which gives the same pixels for a convex triangle;
- window coordinates are snapped to 1/256 pixel, as llvmpipe's fixed point does;
- a pixel is covered when its centre (x + 0.5, y + 0.5) is inside; a centre exactly on an
  edge belongs to the triangle for which that edge is a left or bottom edge, so a shared
  edge is drawn exactly once (each edge function is evaluated in one canonical vertex
  order, so both triangles sharing an edge compute exactly opposite values);
- the depth test is GL_LESS; at exactly equal depth the triangle drawn first (lowest
  index) wins, as it does in OpenGL; there is no culling.

How: each (clipped) triangle's screen bounding box is cut into `tile` x `tile` pixel
tiles; one flat work list of (triangle, tile) items is processed in fixed-size chunks in
a `lax.while_loop`, so the cost grows with pixels covered by boxes plus triangles, never
with their product, and shapes stay static under `jit` (the loop count is dynamic).
Two passes over the work list, in one loop: the first scatters the minimum depth per
pixel, the second the lowest triangle index whose depth equals that minimum. Triangles
whose bounding box fits in `small_tile` pixels skip the work list (one vectorised pass).

The edge test is exact, in integers of 1/256 pixel: plain int32 products for triangles
spanning under 128 pixels (every one of a dense mesh), 45-bit products from 12-bit limbs
for wider ones (chosen per chunk of the work list), float32 beyond the guard band.
"""

from __future__ import annotations

import functools

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._camera import Camera
from ._limits import MAX_IMAGE_SIDE as MAX_IMAGE_SIDE  # the largest image side, and why
from ._mesh import Mesh

# Triangles whose vertices all lie within this many pixels of the origin get the exact
# integer edge test; others (rare: huge, mostly off-screen) a float32 one.
_GUARD_BAND = 8192.0
_SUBPIXEL = 256.0  # llvmpipe snaps window coordinates to 1/256 pixel (FIXED_ORDER 8)


class Fragments(eqx.Module):
    """What the rasteriser found at each pixel; row 0 is the top of the image.

    Fields:
        triangle: (H, W) int32 index into the mesh's faces of the visible triangle, -1 where
            nothing is drawn.
        barycentric: (H, W, 3) perspective-correct barycentric coordinates of the pixel
            centre in that triangle (they sum to 1; zero where nothing is drawn).
            Differentiable with respect to vertices and camera.
        depth: (H, W) window-space depth in [0, 1] (glDepthRange(0, 1)); 1 where empty.
        front_facing: (H, W) bool, counter-clockwise in window coordinates (GL_CCW).
        coverage: (H, W) bool, a triangle was drawn here.
    """

    triangle: Int[Array, "H W"]
    barycentric: Float[Array, "H W 3"]
    depth: Float[Array, "H W"]
    front_facing: Bool[Array, "H W"]
    coverage: Bool[Array, "H W"]

    @property
    def shape(self) -> tuple[int, int]:
        return self.triangle.shape


def _clip_near(cx, cy, cz, cw, near):
    """Clip triangles to the near plane z + w >= 0 (Sutherland-Hodgman), in clip space.

    Args: per-corner lists of three (F,) arrays of clip coordinates; near, the camera's
    near distance (), which is w on the near plane.
    Returns: the clipped polygon's (at most 4) vertices as a list of (x, y, z, w) tuples
    of (F,) arrays, and its vertex count (F,). Triangle (0, 1, 2) and, for a quad,
    (0, 2, 3) cover it with the input's winding kept.

    A vertex made on the near plane gets x and y by interpolation and z = -near,
    w = near: exactly what they are there. Interpolating z and w as well (Mesa's way)
    subtracts numbers of the size of the triangle's depth to get one of the size of
    near, which a near plane far closer than the triangle does not survive: a ground
    plane 1e6 across under a near plane at 0.01 came out with w wrong by ~0.06, of
    either sign, and covered a third of the sky.
    """
    d = [cz[i] + cw[i] for i in range(3)]
    inside = [di >= 0 for di in d]
    on_plane_w = jnp.broadcast_to(jnp.asarray(near, cw[0].dtype), cw[0].shape)
    slots, keep = [], []
    for i in range(3):
        j = (i + 1) % 3
        crosses = inside[i] != inside[j]
        t = jnp.where(crosses, d[i] / jnp.where(crosses, d[i] - d[j], 1.0), 0.0)
        vi = (cx[i], cy[i], cz[i], cw[i])
        vj = (cx[j], cy[j], cz[j], cw[j])
        x, y = (a + t * (b - a) for a, b in zip(vi[:2], vj[:2]))
        slots += [vi, (x, y, -on_plane_w, on_plane_w)]
        keep += [inside[i], crosses]
    # Compact the kept slots in order; elementwise selects (not a sort) keep this one fused
    # loop over triangles.
    position, running = [], 0
    for k in keep:
        running = running + k.astype(jnp.int32)
        position.append(running - 1)
    poly = []
    for p in range(4):
        chosen = [keep[j] & (position[j] == p) for j in range(6)]
        poly.append(tuple(sum(jnp.where(chosen[j], slots[j][c], 0.0) for j in range(6))
                          for c in range(4)))
    return poly, running


# Edge functions of triangles whose vertices span less than this (1/256 pixel units, so
# 128 pixels) are exact in plain int32: |dx|, |dy|, |pixel - vertex| < 2^15 at every pixel
# centre of the box, so each product is < 2^30 and their difference < 2^31.
_INT32_SPAN = 1 << 15


def _setup(xs, ys, zs, ok, width, height):
    """Per-triangle data for the coverage test, from snapped window coordinates.

    Args: per-corner lists of three (T,) arrays of window x, y (snapped) and z; ok (T,).
    Returns: a table, a dict of (T,) arrays (one array per column, not one (T, C) array:
    the columns are built and read one at a time, and stacking them costs a strided copy):
        x0, y0, x1, y1: int pixel box (inclusive); ties: int bit k set if edge k owns
        pixel centres on it; in_band, narrow: bool, coordinates within the guard band /
        spans < 128 px (plain int32 edge test exact); for each edge k (corner k to k+1,
        counter-clockwise): iox, ioy, idx, idy (int origin and direction in 1/256 px, in
        canonical order), sg (int +1 or -1: canonical order reverses the edge), fox, foy,
        fdx, fdy (the same in float pixels, for the out-of-band test); for edges 0 and 1,
        dz (depth of the opposite corner minus zr); zr: depth of corner 1, opposite edge 2
        (the reference the depth is interpolated from); inv_area: 1 / (2 * area) in
        1/65536 px^2 units (T,);
    and (T,) bools ok and ccw.
    """
    area2 = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (ys[1] - ys[0]) * (xs[2] - xs[0])
    ccw = area2 > 0
    # Orient every triangle counter-clockwise (swap corners 1 and 2 of clockwise ones) so
    # that inside is E > 0 for all three edge functions.
    xs = [xs[0], jnp.where(ccw, xs[1], xs[2]), jnp.where(ccw, xs[2], xs[1])]
    ys = [ys[0], jnp.where(ccw, ys[1], ys[2]), jnp.where(ccw, ys[2], ys[1])]
    zs = [zs[0], jnp.where(ccw, zs[1], zs[2]), jnp.where(ccw, zs[2], zs[1])]
    ixs, iys = [_to_fixed(v) for v in xs], [_to_fixed(v) for v in ys]
    tab, ties, span = {}, 0, 0
    for k in range(3):  # edge k runs from corner k to corner k+1, opposite corner k+2
        a, b = k, (k + 1) % 3
        dx, dy = xs[b] - xs[a], ys[b] - ys[a]
        tie = (dy < 0) | ((dy == 0) & (dx > 0))  # a left or a bottom edge owns its pixels
        swap = (xs[a] > xs[b]) | ((xs[a] == xs[b]) & (ys[a] > ys[b]))  # canonical order: shared edges agree
        first, second = (lambda u, v: jnp.where(swap, v, u)), (lambda u, v: jnp.where(swap, u, v))
        tab[f"fox{k}"], tab[f"foy{k}"] = first(xs[a], xs[b]), first(ys[a], ys[b])
        tab[f"fdx{k}"] = second(xs[a], xs[b]) - tab[f"fox{k}"]
        tab[f"fdy{k}"] = second(ys[a], ys[b]) - tab[f"foy{k}"]
        tab[f"iox{k}"], tab[f"ioy{k}"] = first(ixs[a], ixs[b]), first(iys[a], iys[b])
        tab[f"idx{k}"] = second(ixs[a], ixs[b]) - tab[f"iox{k}"]
        tab[f"idy{k}"] = second(iys[a], iys[b]) - tab[f"ioy{k}"]
        tab[f"sg{k}"] = jnp.where(swap, -1, 1).astype(jnp.int32)
        if k < 2:
            tab[f"dz{k}"] = zs[(k + 2) % 3] - zs[1]
        span = jnp.maximum(span, jnp.maximum(jnp.abs(tab[f"idx{k}"]), jnp.abs(tab[f"idy{k}"])))
        ties = ties + (tie.astype(jnp.int32) << k)
    tab["zr"] = zs[1]
    area2 = jnp.abs(area2)
    ok = ok & (area2 > 0)
    tab["inv_area"] = 1.0 / (jnp.where(ok, area2, 1.0) * (_SUBPIXEL * _SUBPIXEL))
    lo_x, hi_x = jnp.minimum(jnp.minimum(xs[0], xs[1]), xs[2]), jnp.maximum(jnp.maximum(xs[0], xs[1]), xs[2])
    lo_y, hi_y = jnp.minimum(jnp.minimum(ys[0], ys[1]), ys[2]), jnp.maximum(jnp.maximum(ys[0], ys[1]), ys[2])
    big = float(1 << 24)  # keeps the float -> int conversion in range
    tab["x0"] = jnp.clip(jnp.ceil(jnp.clip(lo_x, -big, big) - 0.5), 0, width).astype(jnp.int32)
    tab["x1"] = jnp.clip(jnp.floor(jnp.clip(hi_x, -big, big) - 0.5), -1, width - 1).astype(jnp.int32)
    tab["y0"] = jnp.clip(jnp.ceil(jnp.clip(lo_y, -big, big) - 0.5), 0, height).astype(jnp.int32)
    tab["y1"] = jnp.clip(jnp.floor(jnp.clip(hi_y, -big, big) - 0.5), -1, height - 1).astype(jnp.int32)
    ok = ok & (tab["x1"] >= tab["x0"]) & (tab["y1"] >= tab["y0"])
    in_band = jnp.ones_like(ok)
    for v in xs + ys:
        in_band = in_band & (jnp.abs(v) <= _GUARD_BAND)
    tab["ties"], tab["in_band"] = ties, in_band
    tab["narrow"] = in_band & (span < _INT32_SPAN)
    return tab, ok, ccw


def packed_indices(mask: Bool[Array, " N"]) -> tuple[Int[Array, " N"], Int[Array, ""]]:
    """(indices of the true entries of `mask`, in order, then zeros; how many are true).

    A cumulative sum and one scatter: the static-shape `jnp.nonzero(mask, size=N)`.
    """
    n = mask.shape[0]
    slot = jnp.where(mask, jnp.cumsum(mask, dtype=jnp.int32) - 1, n)
    order = jnp.zeros(n, jnp.int32).at[slot].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    return order, jnp.sum(mask, dtype=jnp.int32)


def _to_fixed(v):
    """Pixels -> integer 1/256 pixel units (exact for snapped, in-band values)."""
    return jnp.round(jnp.clip(v, -2 * _GUARD_BAND, 2 * _GUARD_BAND) * _SUBPIXEL).astype(jnp.int32)


def _sign_of_cross(a, b, c, d):
    """Exact sign of a*b - c*d for int32 values below 2^22 in magnitude.

    The products need 45 bits; they are formed from 12-bit limbs in int32, carries
    propagated, and the sign read from the top limb. This is what makes the coverage
    test agree with llvmpipe's fixed point for pixel centres exactly on (or within
    float32 rounding of) an edge, for triangles too wide for the plain int32 test.
    """
    a1, a0 = a >> 12, a & 4095
    b1, b0 = b >> 12, b & 4095
    c1, c0 = c >> 12, c & 4095
    d1, d0 = d >> 12, d & 4095
    high = a1 * b1 - c1 * d1
    mid = a1 * b0 + a0 * b1 - c1 * d0 - c0 * d1
    low = a0 * b0 - c0 * d0
    mid = mid + (low >> 12)
    low = low & 4095
    high = high + (mid >> 12)
    mid = mid & 4095
    return jnp.where(high != 0, jnp.sign(high), ((mid | low) != 0).astype(jnp.int32))


@functools.partial(jax.jit, static_argnames=("tile", "width", "n_pix", "wide"))
def _lanes(tab, tx, ty, valid, tile, width, n_pix, wide):
    """Coverage and depth of a batch of tiles.

    Args:
        tab: the triangles' table (`_setup`), rows gathered to (C,) per column.
        tx, ty: (C,) pixel coordinates of each tile's lower-left pixel.
        valid: (C,) whether the item is real.
        tile: static tile side.
        wide: static; False when every valid item's triangle is `narrow` (the plain int32
            edge function is exact), True for the general test (45-bit products from limbs
            within the guard band, float32 beyond it).
    Returns: (C, tile*tile) flat pixel indices (n_pix where not covered) and depths.

    Jitted although it is only called inside `visibility`: JAX traces a jitted function
    once per input shape, and both depth passes call it with the same shapes.
    """
    col = lambda name: tab[name][:, None]
    off = jnp.arange(tile * tile, dtype=jnp.int32)
    px = tx[:, None] + off % tile
    py = ty[:, None] + off // tile
    inside = valid[:, None] & (px <= col("x1")) & (py <= col("y1"))
    # Pixel centres in 1/256 pixel units: exact integers.
    fx = px * int(_SUBPIXEL) + int(_SUBPIXEL) // 2
    fy = py * int(_SUBPIXEL) + int(_SUBPIXEL) // 2
    # Depth from corner 1's plus the weighted differences from it (corner 1 is opposite
    # edge 2, whose weight then multiplies zero and is left out): a triangle of constant
    # depth gets exactly that depth, where sum_k e_k z_k * inv_area, the weights summing to
    # 1 only to rounding, made depths 1 of a tiny near plane 1 - 2e-7, drawn (Mesa's
    # plane equation is exact there too).
    depth = 0.0
    for k in range(3):
        ex, ey = fx - col(f"iox{k}"), fy - col(f"ioy{k}")
        sg = col(f"sg{k}")
        if wide:
            cx, cy = px.astype(tab["inv_area"].dtype) + 0.5, py.astype(tab["inv_area"].dtype) + 0.5
            e = sg * (col(f"fdx{k}") * (cy - col(f"foy{k}")) - col(f"fdy{k}") * (cx - col(f"fox{k}")))
            e = e * (_SUBPIXEL * _SUBPIXEL)  # the units of the narrow branch
            exact = _sign_of_cross(col(f"idx{k}"), ey, col(f"idy{k}"), ex) * sg
            side = jnp.where(col("in_band"), exact, jnp.sign(e).astype(jnp.int32))
        else:
            edge = (col(f"idx{k}") * ey - col(f"idy{k}") * ex) * sg  # exact: see _INT32_SPAN
            side, e = edge, edge.astype(tab["inv_area"].dtype)
        tie = ((col("ties") >> k) & 1) == 1
        inside = inside & ((side > 0) | ((side == 0) & tie))
        if k < 2:
            depth = depth + e * col(f"dz{k}")
    depth = col("zr") + depth * col("inv_area")
    # GL_LESS against a depth buffer cleared to 1; a miss has depth 2. The pixel index
    # is read from the depth, not from the edge tests: XLA fuses the tests into each
    # consumer, so two outputs that both need them would evaluate them twice.
    depth = jnp.where(inside & (depth < 1.0), depth, 2.0)
    return jnp.where(depth < 1.0, py * width + px, n_pix), depth


def _triangle_table(cs, faces, width: int, height: int, near):
    """The `_setup` table of the 2F sub-triangles that near clipping can make.

    Args: cs (V, 4) clip coordinates (no gradient), faces (F, 3), near () the camera's
    near distance (no gradient).
    Returns: (table, ok, ccw) for 2F rows: row f is face f (clipped to its first triangle),
    row F + f the second triangle of face f where clipping made a quad (else not ok).
    (Skipping the clip with a `lax.cond` where no vertex is behind the near plane saved
    nothing measurable, bunny at 512: 50.0 vs 49.8 ms, and cost 0.6 s of compilation.)
    """
    corner = [cs[faces[:, i]] for i in range(3)]

    def window(v, n_poly):
        inv_w = 1.0 / jnp.where(n_poly >= 3, v[3], 1.0)
        x = v[0] * inv_w * (width / 2) + (width / 2)
        y = v[1] * inv_w * (height / 2) + (height / 2)
        z = v[2] * inv_w * 0.5 + 0.5
        # llvmpipe snaps to 1/256 pixel before its fixed-point edge tests.
        return jnp.round(x * _SUBPIXEL) / _SUBPIXEL, jnp.round(y * _SUBPIXEL) / _SUBPIXEL, z

    def setup(wins, ok):
        xs, ys, zs = ([w[c] for w in wins] for c in range(3))
        finite = ok
        for v in xs + ys + zs:
            finite = finite & jnp.isfinite(v)
        xs = [jnp.where(finite, v, 0.0) for v in xs]
        ys = [jnp.where(finite, v, 0.0) for v in ys]
        return _setup(xs, ys, zs, finite, width, height)

    def clipped():
        poly, n_poly = _clip_near(*[[c[:, k] for c in corner] for k in range(4)], near)
        win = [window(v, n_poly) for v in poly]
        halves = [(0, 1, 2), (0, 2, 3)]
        wins = [tuple(jnp.concatenate([win[a][c], win[b][c]]) for c in range(3)) for a, b in zip(*halves)]
        return setup(wins, jnp.concatenate([n_poly >= 3, n_poly == 4]))

    return clipped()


class Visibility(NamedTuple):
    """What the discrete part of `rasterize` found, per pixel, in OpenGL's row order
    (pixel index = row counted from the bottom * width + column), before barycentrics.

    Fields: face (P,) int32 visible face, -1 where empty; depth (P,) window depth, 1
    where empty; front_facing, coverage (P,) bool; clip (V, 4) the vertices' clip
    coordinates (differentiable), from which `barycentrics` interpolates.
    """

    face: Int[Array, " P"]
    depth: Float[Array, " P"]
    front_facing: Bool[Array, " P"]
    coverage: Bool[Array, " P"]
    clip: Float[Array, "V 4"]


def rasterize(mesh: Mesh, camera: Camera, width: int, height: int, *, tile: int = 8,
              small_tile: int = 4, chunk: int | None = None) -> Fragments:
    """Find the visible triangle and its barycentrics at every pixel centre.

    Args:
        mesh: the triangles, world coordinates.
        camera: look-at camera and perspective projection (aspect = width / height).
        width, height: image size in pixels (static).
        tile: side in pixels of the tiles that larger bounding boxes are cut into (static).
        small_tile: triangles whose bounding box fits in small_tile x small_tile pixels
            (most of a dense mesh) are tested in one vectorised pass, without the work
            list (static).
        chunk: tiles processed per loop step (static); trades memory for loop overhead.
            Default: from 128 for meshes under ~16k triangles to 1024 from ~64k on (a
            step costs ~0.1 ms of overhead; bunny at 1024x1024: 200 ms at 256, 139 ms at
            1024; suzanne at 128x128: 2.1 ms at 128, 2.5 ms at 1024).

    Returns:
        `Fragments` of shape (height, width), row 0 at the top.

    Visibility is not differentiable (it is piecewise constant); barycentrics are, with
    respect to vertices and camera, at fixed visibility.
    """
    vis = visibility(mesh, camera, width, height, tile=tile, small_tile=small_tile, chunk=chunk)
    width, height = int(width), int(height)
    bary = barycentrics(vis, mesh.faces, jnp.arange(width * height, dtype=jnp.int32), width, height)

    def image(x):  # GL rows go bottom-up; images top-down
        return jnp.flip(x.reshape((height, width) + x.shape[1:]), axis=0)

    return Fragments(
        triangle=image(vis.face),
        barycentric=image(bary),
        depth=image(vis.depth),
        front_facing=image(vis.front_facing),
        coverage=image(vis.coverage),
    )


def visibility(mesh: Mesh, camera: Camera, width: int, height: int, *, tile: int = 8,
               small_tile: int = 4, chunk: int | None = None) -> Visibility:
    """The visible face at every pixel centre (the discrete part of `rasterize`; see there)."""
    width, height = int(width), int(height)
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise ValueError(f"image size must be positive and at most {MAX_IMAGE_SIDE} a side, "
                         f"got {width}x{height}")
    if mesh.faces.shape[0] == 0:
        raise ValueError("mesh has no faces")
    dtype = mesh.vertices.dtype
    # Modelview, then projection, as two products (not one combined matrix) and the
    # viewport below as x * (1/w) * scale + offset: the order of Mesa's float32 arithmetic,
    # so that snapped vertices land on the same 1/256 pixel as llvmpipe's far more often.
    view = camera.view_matrix()
    proj = camera.projection_matrix(width / height)
    eye = mesh.vertices @ view[:3, :3].T + view[:3, 3]
    eye_h = jnp.concatenate([eye, jnp.ones_like(eye[:, :1])], axis=1)
    clip = eye_h @ proj.T  # (V, 4)
    n_faces = mesh.faces.shape[0]
    n_pix = width * height
    if chunk is None:
        chunk = min(1024, max(128, 1 << max(n_faces // 64, 1).bit_length() - 1))

    # -------- discrete part: which triangle wins each pixel (no gradient) --------
    tab, ok, ccw = _triangle_table(jax.lax.stop_gradient(clip), mesh.faces, width, height,
                                   jax.lax.stop_gradient(camera.near))
    n_sub = 2 * n_faces

    # Small boxes (most triangles of a dense mesh) in one pass over the first halves.
    first = {k: v[:n_faces] for k, v in tab.items()}
    small = ok[:n_faces] & first["narrow"] & (first["x1"] - first["x0"] < small_tile) \
        & (first["y1"] - first["y0"] < small_tile)
    direct = _lanes(first, first["x0"], first["y0"], small, small_tile, width, n_pix, wide=False)
    direct_ids = jnp.broadcast_to(jnp.arange(n_faces, dtype=jnp.int32)[:, None], direct[0].shape)

    # Everything else through a work list of (triangle, tile) items.
    is_small = jnp.concatenate([small, jnp.zeros(n_faces, bool)])
    nx = jnp.maximum((tab["x1"] - tab["x0"] + tile) // tile, 1)
    ny = jnp.maximum((tab["y1"] - tab["y0"] + tile) // tile, 1)
    count = jnp.where(ok & ~is_small, nx * ny, 0)
    # The work list: item k is tile k - start[t] of triangle t, over the triangles that
    # have items, packed in order. A chunk's items then belong to at most `chunk`
    # consecutive packed triangles, found from a window of their ends with a scatter and
    # a cumulative sum, where a binary search over all ends was a loop of ~18 steps in
    # each step (bunny at 1024x1024: 115 -> 101 ms).
    packed, n_active = packed_indices(count > 0)
    packed_count = jnp.where(jnp.arange(n_sub) < n_active, count[packed], 0)
    packed_ends = jnp.cumsum(packed_count)
    packed_starts = packed_ends - packed_count
    total = packed_ends[-1]
    # Padded so that a window never runs off the end: ends past the last are "never".
    window_ends = jnp.concatenate([packed_ends, jnp.full(chunk, jnp.iinfo(jnp.int32).max, jnp.int32)])

    def items(step, first):
        # `first`: the packed index of the first triangle whose items reach past step*chunk.
        base = step * chunk
        ends = jax.lax.dynamic_slice(window_ends, (first,), (chunk,))
        # Item base + i belongs to packed triangle first + #{j : ends[j] <= base + i}.
        passed = jnp.zeros(chunk, jnp.int32).at[ends - base].add(1, mode="drop")
        tp = jnp.minimum(first + jnp.cumsum(passed), n_sub - 1)
        k = base + jnp.arange(chunk, dtype=jnp.int32)
        t = packed[tp]
        local = k - packed_starts[tp]
        rows = {name: column[t] for name, column in tab.items()}
        tx = rows["x0"] + (local % nx[t]) * tile
        ty = rows["y0"] + (local // nx[t]) * tile
        valid = k < total
        # The plain int32 test when the whole chunk allows it (almost always); the work
        # list is in triangle order, so the rare wide triangles share few chunks.
        pix, depth = jax.lax.cond(
            jnp.all(rows["narrow"] | ~valid),
            lambda: _lanes(rows, tx, ty, valid, tile, width, n_pix, wide=False),
            lambda: _lanes(rows, tx, ty, valid, tile, width, n_pix, wide=True))
        return first + jnp.sum(ends <= base + chunk, dtype=jnp.int32), (t, pix, depth)

    def zmin(buf, pix, depth):
        return buf.at[pix.ravel()].min(depth.ravel(), mode="drop")

    def pick(buf, zbuf, t, pix, depth):
        # A fragment at the minimum depth is a candidate; the lowest triangle index wins,
        # as the first drawn does under GL_LESS.
        at_min = depth <= zbuf.at[pix].get(mode="fill", fill_value=-1.0)
        pix = jnp.where(at_min, pix, n_pix)
        ids = jnp.broadcast_to(t[:, None], pix.shape) if t.ndim == 1 else t
        return buf.at[pix.ravel()].min(ids.ravel(), mode="drop")

    # Both passes in one loop that goes over the work list twice (steps from n_steps on
    # are the second pass), so that its body, the costliest part of the program to trace,
    # lower and compile, is built once. Each step scatters into both buffers, the pass it
    # is not in with every pixel index out of range (dropped): a `lax.cond` between the
    # two would copy a whole-image buffer at each step. The direct triangles' depths go
    # in first; their pick, which needs the final depth buffer, after (a minimum of ids,
    # so the order does not matter).
    n_steps = (total + chunk - 1) // chunk

    def body(carry):
        step, first, zbuf, winner = carry
        second = step >= n_steps
        first, (t, pix, depth) = items(jnp.where(second, step - n_steps, step),
                                       jnp.where(step == n_steps, 0, first))
        zbuf = zmin(zbuf, jnp.where(second, n_pix, pix), depth)
        winner = pick(winner, zbuf, t, jnp.where(second, pix, n_pix), depth)
        return step + 1, first, zbuf, winner

    start = (jnp.int32(0), jnp.int32(0), zmin(jnp.ones(n_pix, dtype), *direct), jnp.full(n_pix, n_sub, jnp.int32))
    _, _, zbuf, winner = jax.lax.while_loop(lambda c: c[0] < 2 * n_steps, body, start)
    winner = pick(winner, zbuf, direct_ids, *direct)
    covered = winner < n_sub
    safe_winner = jnp.where(covered, winner, 0)
    face = jnp.where(covered, safe_winner % n_faces, -1)
    front = covered & ccw[safe_winner]
    return Visibility(face, zbuf, front, covered, clip)


def barycentrics(vis: Visibility, faces: Int[Array, "F 3"], pixels: Int[Array, " N"],
                 width: int, height: int) -> Float[Array, "N 3"]:
    """Perspective-correct barycentrics of the visible face at `pixels` (flat OpenGL-order
    indices, see `Visibility`), zero where nothing is drawn. Differentiable with respect
    to `vis.clip` (so to vertices and camera), at fixed visibility."""
    clip, n_faces = vis.clip, faces.shape[0]
    dtype = clip.dtype
    face = vis.face[pixels]
    xn = ((pixels % width).astype(dtype) + 0.5) * (2.0 / width) - 1.0
    yn = ((pixels // width).astype(dtype) + 0.5) * (2.0 / height) - 1.0
    # One gather of each pixel's face row (12 clip coordinates), not faces then vertices.
    corners = clip[faces].reshape(n_faces, 12)[jnp.maximum(face, 0)]  # (N, 12): corner i at 4i
    # The plane point that projects to (xn, yn): sum b_i (X_i - xn W_i) = sum b_i (Y_i - yn W_i) = 0,
    # so b = u x v; written out (no batched cross / sum: see `_math.dot3`).
    u = [corners[:, 4 * i] - xn * corners[:, 4 * i + 3] for i in range(3)]
    v = [corners[:, 4 * i + 1] - yn * corners[:, 4 * i + 3] for i in range(3)]
    b = [u[(i + 1) % 3] * v[(i + 2) % 3] - u[(i + 2) % 3] * v[(i + 1) % 3] for i in range(3)]
    s = b[0] + b[1] + b[2]
    good = (face >= 0) & (s != 0)
    inv_s = jnp.where(good, 1.0 / jnp.where(good, s, 1.0), 0.0)
    return jnp.stack([bi * inv_s for bi in b], axis=-1)
