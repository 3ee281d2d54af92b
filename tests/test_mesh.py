"""Mesh loading: fan triangulation in file order, file normals, seam-free smooth normals."""

import numpy as np

import jaxphong as jp


def test_quads_and_polygons_are_fans_in_file_order(tmp_path):
    obj = "\n".join(["v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0", "v 0.5 1.5 0", "v 2 0 0",
                     "f 1 2 3 4", "f 1 2 6", "f 4 3 5 1 2"]) + "\n"
    (tmp_path / "m.obj").write_text(obj)
    mesh = jp.load_obj(tmp_path / "m.obj")
    np.testing.assert_array_equal(np.asarray(mesh.faces),
                                  [[0, 1, 2], [0, 2, 3], [0, 1, 5], [3, 2, 4], [3, 4, 0], [3, 0, 1]])


def test_suzanne_keeps_file_normals_and_triangulates_quads():
    mesh = jp.load_obj(jp.example_path("meshes/suzanne.obj"))
    assert mesh.faces.shape == (968, 3)  # 468 quads -> 936, plus 32 triangles
    n = np.asarray(mesh.normals)
    np.testing.assert_allclose(n[0], np.array([0.744549, -0.641131, 0.186007]) / np.linalg.norm([0.744549, -0.641131, 0.186007]), atol=1e-6)


def test_smooth_normals_are_normalised_sums_of_face_normals():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2]])  # three faces around vertex 0
    n = jp.smooth_normals(v, f)
    np.testing.assert_allclose(n[0], -np.ones(3) / np.sqrt(3), atol=1e-12)


def test_uv_seams_do_not_crease():
    # Two triangles whose shared edge uses duplicated vertices (as a uv seam does).
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], float)
    f = np.array([[0, 1, 2], [3, 5, 4]])
    n = jp.smooth_normals(v, f)
    np.testing.assert_allclose(n[1], n[3])
    np.testing.assert_allclose(n[2], n[4])
    assert not np.allclose(n[1], [0, 0, 1])  # it really is the average of both faces


def test_spot_mesh_has_no_seams_in_its_normals():
    mesh = jp.load_obj(jp.example_path("meshes/spot.obj"))
    v, n = np.asarray(mesh.vertices), np.asarray(mesh.normals)
    _, inverse = np.unique(v, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    for group in range(0, inverse.max() + 1, 97):
        members = np.nonzero(inverse == group)[0]
        np.testing.assert_allclose(n[members], np.broadcast_to(n[members[0]], n[members].shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
