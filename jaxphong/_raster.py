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

_SUBPIXEL = 256.0  # llvmpipe's FIXED_ORDER 8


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


def clip_matrix(camera: Camera, width: int, height: int) -> Float[Array, "4 4"]:
    """World -> clip coordinates: projection @ view, with aspect = width / height."""
    return camera.projection_matrix(width / height) @ camera.view_matrix()


def _clip_near(tri: Float[Array, "F 3 4"]) -> tuple[Float[Array, "F 2 3 4"], Bool[Array, "F 2"]]:
    """Clip triangles (clip coordinates) to the near plane z + w >= 0 (Sutherland-Hodgman).

    Each triangle gives up to two triangles, with the input's winding kept.
    """
    d = tri[..., 2] + tri[..., 3]  # (F, 3), >= 0 inside
    inside = d >= 0
    nxt = jnp.array([1, 2, 0])
    d_next = d[:, nxt]
    v_next = tri[:, nxt]
    crosses = inside != inside[:, nxt]
    denom = jnp.where(crosses, d - d_next, 1.0)
    t = jnp.where(crosses, d / denom, 0.0)[..., None]
    cut = tri + t * (v_next - tri)
    # Slots per edge i: [vertex i if inside, crossing of edge (i, i+1) if any] -> 6 slots.
    slots = jnp.stack([tri, cut], axis=2).reshape(tri.shape[0], 6, 4)
    keep = jnp.stack([inside, crosses], axis=2).reshape(tri.shape[0], 6)
    order = jnp.argsort(~keep, axis=1, stable=True)
    poly = jnp.take_along_axis(slots, order[..., None], axis=1)[:, :4]
    count = keep.sum(axis=1)
    first = poly[:, jnp.array([0, 1, 2])]
    second = poly[:, jnp.array([0, 2, 3])]
    return jnp.stack([first, second], axis=1), jnp.stack([count >= 3, count == 4], axis=1)


def _edge_setup(xy: Float[Array, "T 3 2"]):
    """Per-triangle edge data for the coverage test, after orienting each triangle CCW."""
    e01 = xy[:, 1] - xy[:, 0]
    e02 = xy[:, 2] - xy[:, 0]
    area2 = e01[:, 0] * e02[:, 1] - e01[:, 1] * e02[:, 0]
    ccw = area2 > 0
    # Orient CCW (swap vertices 1 and 2 of clockwise ones) so "inside" is E > 0 for all.
    perm = jnp.where(ccw[:, None], jnp.array([0, 1, 2]), jnp.array([0, 2, 1]))
    v = jnp.take_along_axis(xy, perm[..., None], axis=1)
    a = v  # edge k goes from vertex k to vertex k+1; it is opposite vertex k+2
    b = v[:, jnp.array([1, 2, 0])]
    delta = b - a
    tie = (delta[..., 1] < 0) | ((delta[..., 1] == 0) & (delta[..., 0] > 0))  # left/bottom
    swap = (a[..., 0] > b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] > b[..., 1]))
    origin = jnp.where(swap[..., None], b, a)
    direction = jnp.where(swap[..., None], -delta, delta)
    sign = jnp.where(swap, -1.0, 1.0)
    return perm, jnp.abs(area2), origin, direction, sign, tie


def rasterize(mesh: Mesh, camera: Camera, width: int, height: int, *, tile: int = 4,
              chunk: int = 8192) -> Fragments:
    """Find the visible triangle and its barycentrics at every pixel centre.

    Args:
        mesh: the triangles, world coordinates.
        camera: look-at camera and perspective projection (aspect = width / height).
        width, height: image size in pixels (static).
        tile: side in pixels of the square tiles that bounding boxes are cut into
            (static). Small tiles waste less on small triangles.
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
    mvp = clip_matrix(camera, width, height)
    hom = jnp.concatenate([mesh.vertices, jnp.ones_like(mesh.vertices[:, :1])], axis=1)
    clip = hom @ mvp.T  # (V, 4)
    tri_clip = clip[mesh.faces]  # (F, 3, 4)

    # -------- discrete part: which triangle wins each pixel (no gradient) --------
    sub, sub_ok = _clip_near(jax.lax.stop_gradient(tri_clip))
    n_faces = mesh.faces.shape[0]
    sub = sub.reshape(2 * n_faces, 3, 4)
    sub_ok = sub_ok.reshape(2 * n_faces)
    w = jnp.where(sub_ok[:, None], sub[..., 3], 1.0)
    ndc = sub[..., :3] / w[..., None]
    scale = jnp.array([width / 2, height / 2], dtype)
    win_xy = (ndc[..., :2] + 1.0) * scale
    win_xy = jnp.round(win_xy * _SUBPIXEL) / _SUBPIXEL
    win_z = (ndc[..., 2] + 1.0) / 2
    finite = jnp.all(jnp.isfinite(win_xy), axis=(1, 2)) & jnp.all(jnp.isfinite(win_z), axis=1)
    win_xy = jnp.where(finite[:, None, None], win_xy, 0.0)
    win_z = jnp.where(finite[:, None], win_z, 1.0)

    perm, area2, origin, direction, sign, tie = _edge_setup(win_xy)
    z = jnp.take_along_axis(win_z, perm, axis=1)
    # Depth is interpolated with the edge function opposite each vertex: z = sum E_k z_(k+2) / A.
    z_opp = z[:, jnp.array([2, 0, 1])]
    ok = sub_ok & finite & (area2 > 0)
    ccw = (perm[:, 1] == 1)

    lo = jnp.min(win_xy, axis=1)
    hi = jnp.max(win_xy, axis=1)
    big = jnp.asarray(1 << 24, dtype)  # keep float -> int conversion in range
    x0 = jnp.clip(jnp.ceil(lo[:, 0] - 0.5), 0, width).astype(jnp.int32)
    x1 = jnp.clip(jnp.floor(jnp.clip(hi[:, 0], -big, big) - 0.5), -1, width - 1).astype(jnp.int32)
    y0 = jnp.clip(jnp.ceil(lo[:, 1] - 0.5), 0, height).astype(jnp.int32)
    y1 = jnp.clip(jnp.floor(jnp.clip(hi[:, 1], -big, big) - 0.5), -1, height - 1).astype(jnp.int32)
    nx = jnp.maximum((x1 - x0 + tile) // tile, 0)
    ny = jnp.maximum((y1 - y0 + tile) // tile, 0)
    count = jnp.where(ok, nx * ny, 0)
    ends = jnp.cumsum(count)
    total = ends[-1]
    n_sub = 2 * n_faces
    n_pix = width * height

    offs = jnp.arange(tile * tile, dtype=jnp.int32)
    off_x, off_y = offs % tile, offs // tile

    def lanes(step):
        """Pixel index, depth and coverage of the tile lanes in work chunk `step`."""
        k = step * chunk + jnp.arange(chunk, dtype=jnp.int32)
        t = jnp.minimum(jnp.searchsorted(ends, k, side="right"), n_sub - 1)
        local = k - (ends[t] - count[t])
        nxt = jnp.maximum(nx[t], 1)
        px = (x0[t] + (local % nxt) * tile)[:, None] + off_x
        py = (y0[t] + (local // nxt) * tile)[:, None] + off_y
        valid = (k < total)[:, None] & (px <= x1[t][:, None]) & (py <= y1[t][:, None])
        cx = px.astype(dtype) + 0.5
        cy = py.astype(dtype) + 0.5
        o, d = origin[t], direction[t]  # (C, 3, 2)
        e = (d[:, None, :, 0] * (cy[..., None] - o[:, None, :, 1])
             - d[:, None, :, 1] * (cx[..., None] - o[:, None, :, 0]))
        e = e * sign[t][:, None, :]  # (C, S*S, 3)
        inside = jnp.all((e > 0) | ((e == 0) & tie[t][:, None, :]), axis=-1)
        depth = jnp.sum(e * z_opp[t][:, None, :], axis=-1) / area2[t][:, None]
        hit = valid & inside & (depth < 1.0)
        pix = jnp.where(hit, py * width + px, n_pix)  # n_pix: out of range, dropped
        return t, pix, depth

    def run(update, init):
        def cond(carry):
            return carry[0] * chunk < total

        def body(carry):
            step, buf = carry
            return step + 1, update(buf, *lanes(step))

        return jax.lax.while_loop(cond, body, (jnp.int32(0), init))[1]

    zbuf = run(lambda buf, t, pix, depth: buf.at[pix.ravel()].min(depth.ravel(), mode="drop"),
               jnp.ones(n_pix, dtype))

    def pick(buf, t, pix, depth):
        at_min = depth <= zbuf.at[pix].get(mode="fill", fill_value=-1.0)
        pix = jnp.where(at_min, pix, n_pix)
        ids = jnp.broadcast_to(t[:, None], pix.shape)
        return buf.at[pix.ravel()].min(ids.ravel(), mode="drop")

    winner = run(pick, jnp.full(n_pix, n_sub, jnp.int32))
    covered = winner < n_sub
    safe_winner = jnp.where(covered, winner, 0)
    face = jnp.where(covered, safe_winner // 2, -1)
    front = covered & ccw[safe_winner]

    # -------- differentiable part: perspective-correct barycentrics of the face --------
    pix = jnp.arange(n_pix, dtype=jnp.int32)
    xn = ((pix % width).astype(dtype) + 0.5) * (2.0 / width) - 1.0
    yn = ((pix // width).astype(dtype) + 0.5) * (2.0 / height) - 1.0
    corners = tri_clip[jnp.maximum(face, 0)]  # (P, 3, 4)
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
