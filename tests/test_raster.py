"""The rasteriser on its own: pixel centres, the edge tie rule, watertightness, clipping."""

import functools

import jax
import numpy as np
import pytest

import jaxphong as jp

W = H = 32


def ortho_like_camera():
    # A camera far away with a tiny fov is nearly orthographic; we only need exact window
    # coordinates, which we get by placing vertices through the inverse of the projection.
    return jp.Camera(eye=[0, 0, 2], target=[0, 0, 0], up=[0, 1, 0], fovy_deg=90, near=1, far=3)


def window_to_world(xy, z_plane=0.0):
    """World points on z = z_plane that land exactly on window coordinates xy (pixels, y up)."""
    xy = np.asarray(xy, float)
    ndc = xy / np.array([W, H]) * 2 - 1
    depth = 2 - z_plane  # camera at z = 2, fov 90: ndc = x / depth
    return np.c_[ndc * depth, np.full(len(xy), z_plane)]


rasterize = jax.jit(functools.partial(jp.rasterize, width=W, height=H))


def covered_gl(mesh):
    """Coverage with GL's row order (row 0 at the bottom), for reading edge cases."""
    return np.asarray(rasterize(mesh, ortho_like_camera()).coverage)[::-1]


def test_pixel_centre_rule_and_left_bottom_tie_rule():
    # An axis-aligned square whose edges pass exactly through pixel centres 4.5 and 10.5:
    # the left and bottom edges own their centres; the right and top edges do not.
    corners = window_to_world([[4.5, 4.5], [10.5, 4.5], [10.5, 10.5], [4.5, 10.5]])
    mesh = jp.Mesh(corners, [[0, 1, 2], [0, 2, 3]])
    cov = covered_gl(mesh)
    cols = np.nonzero(cov.any(axis=0))[0]
    rows = np.nonzero(cov.any(axis=1))[0]
    assert cols.tolist() == list(range(4, 10))
    assert rows.tolist() == list(range(4, 10))
    assert cov.sum() == 36


def test_shared_edges_are_drawn_exactly_once():
    # A fan of triangles around a vertex at a pixel centre, with edges through pixel
    # centres at many slopes: each pixel in the union is covered by exactly one triangle.
    centre = np.array([16.5, 16.5])
    angles = np.linspace(0, 2 * np.pi, 13)[:-1]
    rim = centre + 12 * np.c_[np.cos(angles), np.sin(angles)]
    rim = np.round(rim * 2) / 2  # on half-pixel positions: many centres exactly on edges
    pts = window_to_world(np.vstack([centre, rim]))
    faces = [[0, 1 + i, 1 + (i + 1) % 12] for i in range(12)]
    union = covered_gl(jp.Mesh(pts, faces))
    count = sum(covered_gl(jp.Mesh(pts, [f])).astype(int) for f in faces)
    assert count.max() == 1, "a pixel was drawn twice"
    np.testing.assert_array_equal(count == 1, union)
    assert union.sum() > 300


def test_triangle_index_and_barycentrics():
    pts = window_to_world([[2, 2], [30, 2], [2, 30]])
    mesh = jp.Mesh(pts, [[0, 1, 2]])
    fr = rasterize(mesh, ortho_like_camera())
    tri, bary, cov = (np.asarray(x) for x in (fr.triangle, fr.barycentric, fr.coverage))
    assert set(np.unique(tri[cov])) == {0} and (tri[~cov] == -1).all()
    np.testing.assert_allclose(bary[cov].sum(-1), 1, atol=1e-6)
    assert (bary[cov] >= -1e-6).all()
    # Barycentrics reproduce the pixel centres (a planar, fronto-parallel triangle).
    r, c = 20, 5  # row 20 from the top
    x, y = c + 0.5, H - r - 0.5
    expected_xy = bary[r, c] @ np.array([[2, 2], [30, 2], [2, 30]], float)
    np.testing.assert_allclose(expected_xy, [x, y], atol=1e-4)
    assert np.asarray(fr.front_facing)[cov].all()


def test_depth_test_less_and_first_drawn_wins_ties():
    near = window_to_world([[0, 0], [32, 0], [0, 32]], z_plane=0.5)
    far = window_to_world([[0, 0], [32, 0], [0, 32]], z_plane=0.0)
    fr = rasterize(jp.Mesh(np.vstack([far, near]), [[0, 1, 2], [3, 4, 5]]), ortho_like_camera())
    assert set(np.unique(np.asarray(fr.triangle)[np.asarray(fr.coverage)])) == {1}
    same = window_to_world([[0, 0], [32, 0], [0, 32]])
    fr = rasterize(jp.Mesh(np.vstack([same, same]), [[0, 1, 2], [3, 4, 5]]), ortho_like_camera())
    assert set(np.unique(np.asarray(fr.triangle)[np.asarray(fr.coverage)])) == {0}


def test_clockwise_triangles_are_drawn_back_facing():
    pts = window_to_world([[2, 2], [2, 30], [30, 2]])
    fr = rasterize(jp.Mesh(pts, [[0, 1, 2]]), ortho_like_camera())
    cov = np.asarray(fr.coverage)
    assert cov.sum() > 300 and not np.asarray(fr.front_facing)[cov].any()


def _ray_cast(vertices, faces, camera, width, height):
    """Reference coverage: the nearest triangle hit by each pixel centre's ray beyond near."""
    view = np.asarray(camera.view_matrix(), float)
    f = 1 / np.tan(np.radians(float(camera.fovy_deg)) / 2)
    col, row = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d = np.stack([(col / width * 2 - 1) * (width / height) / f, (1 - row / height * 2) / f,
                  -np.ones_like(col)], -1).reshape(-1, 3)
    eye_v = np.asarray(vertices, float) @ view[:3, :3].T + view[:3, 3]
    best = np.full(len(d), np.inf)
    hit = np.full(len(d), -1)
    for i, (a, b, c) in enumerate(eye_v[np.asarray(faces)]):
        e1, e2 = b - a, c - a
        p = np.cross(d, e2)
        det = p @ e1
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
        tvec = -a
        u = (p @ tvec) * inv
        q = np.cross(tvec, e1)
        v = (q @ d.T) * inv if q.ndim == 1 else np.sum(q * d, -1) * inv
        t = (q @ e2) * inv
        # d has z = -1, so t is the eye-space depth.
        good = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= float(camera.near)) & (t <= float(camera.far)) & (t < best)
        best = np.where(good, t, best)
        hit = np.where(good, i, hit)
    return hit.reshape(height, width)


@pytest.mark.parametrize("eye", [[0.0, 0.3, 0.6], [0.2, -0.1, 0.2], [0.5, 0.5, 0.5]])
def test_near_plane_clipping_matches_ray_casting(eye):
    rng = np.random.default_rng(1)
    verts = rng.uniform(-1, 1, (30, 3))
    faces = rng.integers(0, 30, (20, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    cam = jp.Camera(eye=eye, target=[0, 0, 0], fovy_deg=70, near=0.4, far=10)
    fr = jax.jit(functools.partial(jp.rasterize, width=40, height=30))(jp.Mesh(verts, faces), cam)
    ref = _ray_cast(verts, faces, cam, 40, 30)
    ours = np.asarray(fr.triangle)
    # away from edges the two must agree exactly; edge pixels may differ by rounding
    agree = (ours == ref).mean()
    assert agree > 0.97, agree
    assert (ref >= 0).mean() > 0.1
    view = np.asarray(cam.view_matrix(), float)
    z = (verts @ view[:3, :3].T + view[:3, 3])[:, 2]
    straddles = [i for i in np.unique(ref[ref >= 0])
                 if (z[faces[i]] > -0.4).any() and (z[faces[i]] < -0.4).any()]
    assert straddles, "the test should show triangles cut by the near plane"


def test_degenerate_triangles_and_empty_views_render_without_nan():
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 0]], float)
    faces = [[0, 1, 2], [0, 0, 3], [0, 4, 3]]  # collinear, repeated index, repeated position
    mesh = jp.Mesh(pts, faces, normals=np.zeros((5, 3)))
    for target in ([0, 0, 0], [0, 0, 50]):  # looking at it, and looking away (nothing drawn)
        scene = jp.Scene(mesh=mesh, camera=jp.Camera(eye=[0.3, 0.3, 2], target=target), lights=jp.Light(
            position=[0, 0, 0, 1]), light_model=jp.LightModel(), material=jp.Material(specular=(1, 1, 1, 1)),
            back_material=None, background=np.zeros(4), width=16, height=16)
        for shading in ("flat", "gouraud", "phong"):
            image = np.asarray(jp.render(scene.replace(shading=shading)))
            assert np.isfinite(image).all()


def _reference_coverage(window_xy, faces, size):
    """Exact coverage of each face (row 0 at the bottom) in Python-side int64 arithmetic:
    an independent statement of the rule (inside: every counter-clockwise edge function
    > 0, or = 0 on a left or bottom edge)."""
    q = np.round(np.asarray(window_xy) * 256).astype(np.int64)
    py, px = np.mgrid[0:size, 0:size] * 256 + 128
    out = []
    for f in faces:
        a, b, c = q[f]
        if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0:
            b, c = c, b
        inside = np.ones((size, size), bool)
        for u, v in ((a, b), (b, c), (c, a)):
            dx, dy = v[0] - u[0], v[1] - u[1]
            e = dx * (py - u[1]) - dy * (px - u[0])
            tie = dy < 0 or (dy == 0 and dx > 0)
            inside &= (e > 0) | ((e == 0) & tie)
        out.append(inside)
    return out


@pytest.mark.parametrize("radius", [12, 150])  # spans under 128 px (plain int32 test) and over (limbs)
def test_edge_test_matches_exact_integer_reference(radius):
    size = 384
    centre = np.array([192.5, 192.5])
    angles = np.linspace(0, 2 * np.pi, 10)[:-1] + 0.1
    rim = np.round((centre + radius * np.c_[np.cos(angles), np.sin(angles)]) * 2) / 2
    xy = np.vstack([centre, rim])
    ndc = xy / size * 2 - 1
    pts = np.c_[ndc * 2, np.zeros(len(xy))]  # on z = 0, seen from z = 2 with fov 90
    faces = [[0, 1 + i, 1 + (i + 1) % 9] for i in range(9)]
    camera = ortho_like_camera()
    frags = jp.rasterize(jp.Mesh(pts, faces), camera, size, size)
    triangle = np.asarray(frags.triangle)[::-1]
    expected = _reference_coverage(xy, faces, size)
    for i, cov in enumerate(expected):
        assert np.array_equal(triangle == i, cov), f"face {i}: {np.sum((triangle == i) != cov)} pixels differ"


def test_a_triangle_of_constant_depth_gets_that_depth_exactly():
    # Depth is interpolated from a corner's: sum_k e_k z_k / sum_k e_k, the weights summing
    # to 1 only to rounding, put a triangle at depth 1 (a near plane far closer than the
    # scene: every depth rounds to the far plane's) at 1 - 2e-7, drawn.
    pts = window_to_world([[1.3, 0.7], [31.1, 3.9], [4.2, 30.6]], z_plane=0.37)
    fr = rasterize(jp.Mesh(pts, [[0, 1, 2]]), ortho_like_camera())
    cov, depth = np.asarray(fr.coverage), np.asarray(fr.depth)
    assert cov.sum() > 300
    assert np.unique(depth[cov]).size == 1


@pytest.mark.parametrize("size", [10.0, 1e5, 1e7])
def test_near_clipping_of_a_triangle_much_larger_than_near(size):
    # A triangle from 1e7 behind the eye to 1e7 in front, cut by a near plane at 0.01:
    # interpolating the clipped vertex's z and w (~1e7 to 0.01) in float32 gave a w of
    # either sign; it is set to near, where the vertex is.
    verts = np.array([[-size, -0.3, size], [size, -0.3, size], [0.0, -0.3, -size]])
    cam = jp.Camera(eye=[0, 0, 0], target=[0, -0.2, -1], fovy_deg=60, near=0.01, far=1e4)
    fr = jax.jit(functools.partial(jp.rasterize, width=40, height=30))(jp.Mesh(verts, [[0, 1, 2]]), cam)
    ref = _ray_cast(verts, [[0, 1, 2]], cam, 40, 30)
    assert 0.2 < (ref >= 0).mean() < 0.9
    assert (np.asarray(fr.triangle) == ref).mean() > 0.97
