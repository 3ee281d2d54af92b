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
Two passes: the first scatters the minimum depth per pixel, the second the lowest
triangle index whose depth equals that minimum.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._camera import Camera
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


def _clip_near(cx, cy, cz, cw):
    """Clip triangles to the near plane z + w >= 0 (Sutherland-Hodgman), in clip space.

    Args: per-corner lists of three (F,) arrays of clip coordinates.
    Returns: the clipped polygon's (at most 4) vertices as a list of (x, y, z, w) tuples
    of (F,) arrays, and its vertex count (F,). Triangle (0, 1, 2) and, for a quad,
    (0, 2, 3) cover it with the input's winding kept.
    """
    d = [cz[i] + cw[i] for i in range(3)]
    inside = [di >= 0 for di in d]
    slots, keep = [], []
    for i in range(3):
        j = (i + 1) % 3
        crosses = inside[i] != inside[j]
        t = jnp.where(crosses, d[i] / jnp.where(crosses, d[i] - d[j], 1.0), 0.0)
        vi = (cx[i], cy[i], cz[i], cw[i])
        vj = (cx[j], cy[j], cz[j], cw[j])
        slots += [vi, tuple(a + t * (b - a) for a, b in zip(vi, vj))]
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


def _setup(xs, ys, zs, ok, width, height):
    """Per-triangle data for the coverage test, from snapped window coordinates.

    Args: per-corner lists of three (T,) arrays of window x, y (snapped) and z; ok (T,).
    Returns: a float table (T, 19) [origin x, y, direction x, y, sign per edge; depth
    coefficient per edge; 1 / (2 area)], an int table (T, 18) [x0, y0, x1, y1, tie bits,
    in-band flag, then origin x, y and direction x, y per edge in 1/256 pixel units], and
    (T,) bools ok and ccw.
    """
    area2 = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (ys[1] - ys[0]) * (xs[2] - xs[0])
    ccw = area2 > 0
    # Orient every triangle counter-clockwise (swap corners 1 and 2 of clockwise ones) so
    # that inside is E > 0 for all three edge functions.
    xs = [xs[0], jnp.where(ccw, xs[1], xs[2]), jnp.where(ccw, xs[2], xs[1])]
    ys = [ys[0], jnp.where(ccw, ys[1], ys[2]), jnp.where(ccw, ys[2], ys[1])]
    zs = [zs[0], jnp.where(ccw, zs[1], zs[2]), jnp.where(ccw, zs[2], zs[1])]
    cols, icols, ties = [], [], 0
    for k in range(3):  # edge k runs from corner k to corner k+1, opposite corner k+2
        ax, ay, bx, by = xs[k], ys[k], xs[(k + 1) % 3], ys[(k + 1) % 3]
        dx, dy = bx - ax, by - ay
        tie = (dy < 0) | ((dy == 0) & (dx > 0))  # a left or a bottom edge owns its pixels
        swap = (ax > bx) | ((ax == bx) & (ay > by))  # canonical order: shared edges agree
        edge = [jnp.where(swap, bx, ax), jnp.where(swap, by, ay),
                jnp.where(swap, -dx, dx), jnp.where(swap, -dy, dy)]
        cols += edge + [jnp.where(swap, -1.0, 1.0)]
        icols += [_to_fixed(v) for v in edge]
        ties = ties + (tie.astype(jnp.int32) << k)
    area2 = jnp.abs(area2)
    ok = ok & (area2 > 0)
    cols += [zs[2], zs[0], zs[1], 1.0 / jnp.where(ok, area2, 1.0)]
    lo_x, hi_x = jnp.minimum(jnp.minimum(xs[0], xs[1]), xs[2]), jnp.maximum(jnp.maximum(xs[0], xs[1]), xs[2])
    lo_y, hi_y = jnp.minimum(jnp.minimum(ys[0], ys[1]), ys[2]), jnp.maximum(jnp.maximum(ys[0], ys[1]), ys[2])
    big = float(1 << 24)  # keeps the float -> int conversion in range
    x0 = jnp.clip(jnp.ceil(jnp.clip(lo_x, -big, big) - 0.5), 0, width).astype(jnp.int32)
    x1 = jnp.clip(jnp.floor(jnp.clip(hi_x, -big, big) - 0.5), -1, width - 1).astype(jnp.int32)
    y0 = jnp.clip(jnp.ceil(jnp.clip(lo_y, -big, big) - 0.5), 0, height).astype(jnp.int32)
    y1 = jnp.clip(jnp.floor(jnp.clip(hi_y, -big, big) - 0.5), -1, height - 1).astype(jnp.int32)
    ok = ok & (x1 >= x0) & (y1 >= y0)
    in_band = jnp.ones_like(ok)
    for v in xs + ys:
        in_band = in_band & (jnp.abs(v) <= _GUARD_BAND)
    itab = jnp.stack([x0, y0, x1, y1, ties, in_band.astype(jnp.int32)] + icols, axis=1)
    return jnp.stack(cols, axis=1), itab, ok, ccw


def _to_fixed(v):
    """Pixels -> integer 1/256 pixel units (exact for snapped, in-band values)."""
    return jnp.round(jnp.clip(v, -2 * _GUARD_BAND, 2 * _GUARD_BAND) * _SUBPIXEL).astype(jnp.int32)


def _sign_of_cross(a, b, c, d):
    """Exact sign of a*b - c*d for int32 values below 2^22 in magnitude.

    The products need 45 bits; they are formed from 12-bit limbs in int32, carries
    propagated, and the sign read from the top limb. This is what makes the coverage
    test agree with llvmpipe's fixed point for pixel centres exactly on (or within
    float32 rounding of) an edge.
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


def _lanes(ftab, itab, tx, ty, valid, tile, width, n_pix):
    """Coverage and depth of a batch of tiles.

    Args:
        ftab, itab: (C, 19) and (C, 18) rows of the triangles' tables.
        tx, ty: (C,) pixel coordinates of each tile's lower-left pixel.
        valid: (C,) whether the item is real.
        tile: static tile side.
    Returns: (C, tile*tile) flat pixel indices (n_pix where not covered) and depths.
    """
    off = jnp.arange(tile * tile, dtype=jnp.int32)
    px = tx[:, None] + off % tile
    py = ty[:, None] + off // tile
    inside = valid[:, None] & (px <= itab[:, 2:3]) & (py <= itab[:, 3:4])
    cx = px.astype(ftab.dtype) + 0.5
    cy = py.astype(ftab.dtype) + 0.5
    # Pixel centres in 1/256 pixel units: exact integers.
    fx = px * int(_SUBPIXEL) + int(_SUBPIXEL) // 2
    fy = py * int(_SUBPIXEL) + int(_SUBPIXEL) // 2
    in_band = itab[:, 5:6] == 1
    depth = 0.0
    for k in range(3):
        ox, oy, dx, dy, sg = (ftab[:, 5 * k + c, None] for c in range(5))
        e = sg * (dx * (cy - oy) - dy * (cx - ox))
        iox, ioy, idx, idy = (itab[:, 6 + 4 * k + c, None] for c in range(4))
        exact = _sign_of_cross(idx, fy - ioy, idy, fx - iox) * sg.astype(jnp.int32)
        side = jnp.where(in_band, exact, jnp.sign(e).astype(jnp.int32))
        tie = ((itab[:, 4:5] >> k) & 1) == 1
        inside = inside & ((side > 0) | ((side == 0) & tie))
        depth = depth + e * ftab[:, 15 + k, None]
    depth = depth * ftab[:, 18, None]
    hit = inside & (depth < 1.0)  # GL_LESS against a depth buffer cleared to 1
    return jnp.where(hit, py * width + px, n_pix), depth


def rasterize(mesh: Mesh, camera: Camera, width: int, height: int, *, tile: int = 8,
              small_tile: int = 4, chunk: int = 256) -> Fragments:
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

    Returns:
        `Fragments` of shape (height, width), row 0 at the top.

    Visibility is not differentiable (it is piecewise constant); barycentrics are, with
    respect to vertices and camera, at fixed visibility.
    """
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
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

    # -------- discrete part: which triangle wins each pixel (no gradient) --------
    cs = jax.lax.stop_gradient(clip)
    corner = [cs[mesh.faces[:, i]] for i in range(3)]
    poly, n_poly = _clip_near(*[[c[:, k] for c in corner] for k in range(4)])

    def window(v):
        inv_w = 1.0 / jnp.where(n_poly >= 3, v[3], 1.0)
        x = v[0] * inv_w * (width / 2) + (width / 2)
        y = v[1] * inv_w * (height / 2) + (height / 2)
        z = v[2] * inv_w * 0.5 + 0.5
        # llvmpipe snaps to 1/256 pixel before its fixed-point edge tests.
        return jnp.round(x * _SUBPIXEL) / _SUBPIXEL, jnp.round(y * _SUBPIXEL) / _SUBPIXEL, z

    win = [window(v) for v in poly]
    sub = [(0, 1, 2), (0, 2, 3)]
    xs = [jnp.concatenate([win[a][0], win[b][0]]) for a, b in zip(*sub)]
    ys = [jnp.concatenate([win[a][1], win[b][1]]) for a, b in zip(*sub)]
    zs = [jnp.concatenate([win[a][2], win[b][2]]) for a, b in zip(*sub)]
    ok = jnp.concatenate([n_poly >= 3, n_poly == 4])
    finite = ok
    for v in xs + ys + zs:
        finite = finite & jnp.isfinite(v)
    xs = [jnp.where(finite, v, 0.0) for v in xs]
    ys = [jnp.where(finite, v, 0.0) for v in ys]
    ftab, itab, ok, ccw = _setup(xs, ys, zs, finite, width, height)
    n_sub = 2 * n_faces

    # Small boxes (most triangles of a dense mesh) in one pass over the first halves.
    small = ok[:n_faces] & (itab[:n_faces, 2] - itab[:n_faces, 0] < small_tile) \
        & (itab[:n_faces, 3] - itab[:n_faces, 1] < small_tile)
    direct = _lanes(ftab[:n_faces], itab[:n_faces], itab[:n_faces, 0], itab[:n_faces, 1],
                    small, small_tile, width, n_pix)
    direct_ids = jnp.broadcast_to(jnp.arange(n_faces, dtype=jnp.int32)[:, None], direct[0].shape)

    # Everything else through a work list of (triangle, tile) items.
    is_small = jnp.concatenate([small, jnp.zeros(n_faces, bool)])
    nx = jnp.maximum((itab[:, 2] - itab[:, 0] + tile) // tile, 1)
    ny = jnp.maximum((itab[:, 3] - itab[:, 1] + tile) // tile, 1)
    count = jnp.where(ok & ~is_small, nx * ny, 0)
    ends = jnp.cumsum(count)
    total = ends[-1]

    def items(step):
        k = step * chunk + jnp.arange(chunk, dtype=jnp.int32)
        t = jnp.minimum(jnp.searchsorted(ends, k, side="right"), n_sub - 1)
        local = k - (ends[t] - count[t])
        it = itab[t]
        tx = it[:, 0] + (local % nx[t]) * tile
        ty = it[:, 1] + (local // nx[t]) * tile
        pix, depth = _lanes(ftab[t], it, tx, ty, k < total, tile, width, n_pix)
        return t, pix, depth

    def run(update, init):
        def body(carry):
            step, buf = carry
            return step + 1, update(buf, *items(step))

        return jax.lax.while_loop(lambda c: c[0] * chunk < total, body, (jnp.int32(0), init))[1]

    def zmin(buf, t, pix, depth):
        return buf.at[pix.ravel()].min(depth.ravel(), mode="drop")

    zbuf = zmin(jnp.ones(n_pix, dtype), None, *direct)
    zbuf = run(zmin, zbuf)

    def pick(buf, t, pix, depth):
        # A fragment at the minimum depth is a candidate; the lowest triangle index wins,
        # as the first drawn does under GL_LESS.
        at_min = depth <= zbuf.at[pix].get(mode="fill", fill_value=-1.0)
        pix = jnp.where(at_min, pix, n_pix)
        ids = jnp.broadcast_to(t[:, None], pix.shape) if t.ndim == 1 else t
        return buf.at[pix.ravel()].min(ids.ravel(), mode="drop")

    winner = pick(jnp.full(n_pix, n_sub, jnp.int32), direct_ids, *direct)
    winner = run(pick, winner)
    covered = winner < n_sub
    safe_winner = jnp.where(covered, winner, 0)
    face = jnp.where(covered, safe_winner % n_faces, -1)
    front = covered & ccw[safe_winner]
    # -------- differentiable part: perspective-correct barycentrics of the face --------
    pix = jnp.arange(n_pix, dtype=jnp.int32)
    xn = ((pix % width).astype(dtype) + 0.5) * (2.0 / width) - 1.0
    yn = ((pix // width).astype(dtype) + 0.5) * (2.0 / height) - 1.0
    corners = clip[mesh.faces[jnp.maximum(face, 0)]]  # (P, 3, 4)
    # The plane point that projects to (xn, yn): sum b_i (X_i - xn W_i) = sum b_i (Y_i - yn W_i) = 0.
    u = corners[..., 0] - xn[:, None] * corners[..., 3]
    v = corners[..., 1] - yn[:, None] * corners[..., 3]
    b = jnp.cross(u, v)
    s = jnp.sum(b, axis=-1, keepdims=True)
    good = covered[:, None] & (s != 0)
    bary = jnp.where(good, b / jnp.where(good, s, 1.0), 0.0)

    def image(x):  # GL rows go bottom-up; images top-down
        return jnp.flip(x.reshape((height, width) + x.shape[1:]), axis=0)

    return Fragments(
        triangle=image(face),
        barycentric=image(bary),
        depth=image(zbuf),
        front_facing=image(front),
        coverage=image(covered),
    )
