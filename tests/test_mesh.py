"""Mesh loading: fan triangulation in file order, file normals, seam-free smooth normals;
clear errors for every bad OBJ file (fuzzed)."""

import hashlib
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxphong as jp
from jaxphong import _obj, _obj_read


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


# --- load_obj on bad and unusual input (issue 13) -----------------------------------------

SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 1.5 0\nv 2 0 0\n"  # six vertices


def load(tmp_path, text, name="m.obj"):
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return jp.load_obj(path)


def refused(tmp_path, text, message, name="m.obj"):
    """The MeshError that loading `text` raises; its one line names the file, then `message`."""
    with pytest.raises(jp.MeshError) as info:
        load(tmp_path, text, name)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(tmp_path / name) + ":"), msg
    assert re.search(message, msg), msg
    return msg


def faces(mesh):
    return np.asarray(mesh.faces).tolist()


def test_a_file_of_quads_only_is_fan_triangulated(tmp_path):
    # trimesh returned the quads untriangulated: one quad failed to reshape, three (12
    # indices) became four wrong triangles.
    assert faces(load(tmp_path, SQUARE + "f 1 2 3 4\n")) == [[0, 1, 2], [0, 2, 3]]
    three = load(tmp_path, SQUARE + "f 1 2 3 4\nf 4 3 2 1\nf 2 6 3 5\n")
    assert faces(three) == [[0, 1, 2], [0, 2, 3], [3, 2, 1], [3, 1, 0], [1, 5, 2], [1, 2, 4]]


def test_a_file_of_pentagons_only_is_fan_triangulated(tmp_path):
    mesh = load(tmp_path, SQUARE + "f 4 3 5 1 2\nf 1 2 6 3 4\n")
    assert faces(mesh) == [[3, 2, 4], [3, 4, 0], [3, 0, 1], [0, 1, 5], [0, 5, 2], [0, 2, 3]]


def test_mixed_files_give_the_same_triangles_as_pure_ones(tmp_path):
    quads = faces(load(tmp_path, SQUARE + "f 1 2 3 4\nf 2 6 3 5\n"))
    mixed = faces(load(tmp_path, SQUARE + "f 1 2 3 4\nf 1 2 6\nf 2 6 3 5\n"))
    assert mixed == quads[:2] + [[0, 1, 5]] + quads[2:]


def test_a_face_with_two_vertices_is_refused(tmp_path):
    refused(tmp_path, SQUARE + "f 1 2 3\nf 1 2\n", r"m\.obj:8: face with 2 vertices")
    refused(tmp_path, SQUARE + "f\n", r"m\.obj:7: face with 0 vertices")


def test_index_zero_is_refused_not_read_as_the_last_vertex(tmp_path):
    refused(tmp_path, SQUARE + "f 0 1 2\n", r"m\.obj:7: face index 0 is not valid")
    refused(tmp_path, SQUARE + "f 1/1 2/0 3/1\nvt 0 0\n", r"m\.obj:7: texture coordinate index 0")
    refused(tmp_path, SQUARE + "vn 0 0 1\nf 1//1 2//-0 3//1\n", r"m\.obj:8: normal index 0")


def test_a_directory_is_not_reported_missing(tmp_path):
    (tmp_path / "d.obj").mkdir()
    with pytest.raises(jp.MeshError, match=r"d\.obj: is a directory"):
        jp.load_obj(tmp_path / "d.obj")
    os.mkfifo(tmp_path / "pipe.obj")  # opening it would wait for a writer forever
    with pytest.raises(jp.MeshError, match=r"pipe\.obj: is not a regular file"):
        jp.load_obj(tmp_path / "pipe.obj")
    (tmp_path / "file").write_text("")
    with pytest.raises(jp.MeshError, match=r"file/m\.obj: cannot open mesh file \(Not a directory\)"):
        jp.load_obj(tmp_path / "file" / "m.obj")


def test_a_symlink_loop_says_so(tmp_path):
    os.symlink(tmp_path / "b.obj", tmp_path / "a.obj")
    os.symlink(tmp_path / "a.obj", tmp_path / "b.obj")
    loop = r"a\.obj: cannot open mesh file \(Too many levels of symbolic links\)"  # the OSError's words
    with pytest.raises(jp.MeshError, match=loop):
        jp.load_obj(tmp_path / "a.obj")
    os.symlink(tmp_path / "gone.obj", tmp_path / "dangling.obj")
    with pytest.raises(jp.MeshError, match=r"dangling\.obj: mesh file not found \(a symbolic link"):
        jp.load_obj(tmp_path / "dangling.obj")
    with pytest.raises(jp.MeshError, match=r"absent\.obj: mesh file not found$"):
        jp.load_obj(tmp_path / "absent.obj")


TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


@pytest.mark.parametrize("text,message", [
    (b"v 0 0 0\nv 1 0 0\nv 0 1 \xff\nf 1 2 3\n", r":3: vertex coordinate '\\xff' is not a number"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", r":1: unknown statement '\\x89PNG'"),
    ("v 0 0 0\nv 1e400 0 0\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate '1e400' is not a finite number"),
    ("v 0 0 0\nv 1e39 0 0\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate '1e39' is too large"),
    ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate 'nan' is not a finite number"),
    ("v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate 'inf' is not a finite number"),
    ("v 0 0 0\nv 1_0 0 0\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate '1_0' is not a number"),
    ("v 0 0 0\nv \u0661 0 0\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate '\u0661' is not a number"),
    ("v 0 0 0\nv 1 0 0 1 0 0 7\nv 0 1 0\nf 1 2 3\n", r":2: vertex with 7 numbers"),
    ("v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", r":2: vertex with 2 numbers"),
    ("v 0 0 0\nv 1 0 0 x\nv 0 1 0\nf 1 2 3\n", r":2: vertex coordinate 'x' is not a number"),
    (TRI + "vn 0 0\nf 1//1 2//1 3//1\n", r":4: normal with 2 numbers"),
    (TRI + "vn 0 nan 1\nf 1//1 2//1 3//1\n", r":4: normal component 'nan' is not a finite number"),
    (TRI + "vt\nf 1 2 3\n", r":4: texture coordinate with 0 numbers"),
    (TRI + "vt 0 1e999\nf 1 2 3\n", r":4: texture coordinate '1e999' is not a finite number"),
    (TRI + "f 1// 2// 3//\n", r":4: bad face vertex '1//'"),
    (TRI + "f 1/2/3/4 2 3\n", r":4: bad face vertex '1/2/3/4'"),
    (TRI + "f 1/ 2/ 3/\n", r":4: bad face vertex '1/'"),
    (TRI + "f /1 2 3\n", r":4: bad face vertex '/1'"),
    (TRI + "f 1 2 3.0\n", r":4: face index '3.0' is not an integer"),
    (TRI + "f 1 2 x\n", r":4: face index 'x' is not an integer"),
    (TRI + "f 1 2 3_0\n", r":4: face index '3_0' is not an integer"),
    (TRI + "f 1 2 99999999999999999999999\n", r":4: face index out of range: 99999999999999999999999"),
    (TRI + "f 1 2 4\n", r":4: face index out of range: 4 \(the file has 3 vertices\)"),
    (TRI + "f -1 -2 -4\n", r":4: face index out of range: -4 \(3 vertices before this line\)"),
    ("v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", r":3: face index out of range: -3 \(2 vertices before"),
    (TRI + "vt 0 0\nf 1/1 2/2 3/1\n", r":5: texture coordinate index out of range: 2"),
    (TRI + "vn 0 0 1\nf 1//1 2//1 3//2\n", r":5: normal index out of range: 2"),
    ("", r": no faces found \(an empty mesh\)$"),
    ("# nothing but a comment\n\n", r": no faces found"),
    (TRI + "l 1 2 3\np 1\n", r": no faces found"),
    (TRI + "usemtl\nf 1 2 3\n", r":4: usemtl without a material name"),
    (TRI + "cstype bezier\ncurv 0 1 1 2 3\n", r":4: free-form geometry \(cstype\) is not supported"),
    (TRI + "V 1 2 3\n", r":4: unknown statement 'V'"),
    ("ply\nformat ascii 1.0\n", r":1: unknown statement 'ply'"),
])
def test_bad_files_raise_one_line_mesh_errors(tmp_path, text, message):
    refused(tmp_path, text, message)


def test_more_vertices_than_int32_indices_address(tmp_path, monkeypatch):
    monkeypatch.setattr(_obj_read, "_MAX_VERTICES", 3)  # (the parser's limit)
    load(tmp_path, TRI + "f 1 2 3\n")
    refused(tmp_path, TRI + "v 1 1 0\nf 1 2 3\n", r": 4 vertices, more than int32 face indices can address")
    # Splitting a vertex where normals differ also counts.
    refused(tmp_path, TRI + "vn 0 0 1\nvn 0 0 -1\nf 1//1 2//1 3//1\nf 1//2 3//2 2//2\n",
            r": 6 vertices once split")


def test_negative_indices_count_back_from_the_faces_line(tmp_path):
    # As the Cornell box writes its quads: each refers to the four vertices just before it
    # (trimesh counted from the end of the file and gave every quad the last four).
    text = SQUARE[:32] + "f -4 -3 -2 -1\nv 0 0 1\nv 1 0 1\nv 1 1 1\nf -3 -2 -1\nf 1 -3 -1\n"
    assert faces(load(tmp_path, text)) == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [0, 4, 6]]


def test_comments_continuations_line_ends_and_ignored_statements(tmp_path):
    text = (b"\xef\xbb\xbf# made by a tool \xe9\xe9 (latin-1 bytes in a comment are fine)\r\n"
            b"mtllib m.mtl\r\no thing\r\ng a b\r\ns 1\r\n"
            b"v 0 0 0 1 # w is ignored\r\nv 1 0 0 0.5 0.5 0.5\r\nv 1 1 0\r\nv 0 \\\r\n 1 0\r\n"
            b"vp 0.5\r\nusemtl red#1\r\nf 1 2 \\\n3 4\r\nl 1 2\r\n# last line: a comment \\\nf 1 2 3")
    mesh = load(tmp_path, text)
    assert faces(mesh) == [[0, 1, 2], [0, 2, 3], [0, 1, 2]]
    np.testing.assert_array_equal(np.asarray(mesh.vertices), [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    data = _obj._read_obj(tmp_path / "m.obj")
    assert data.group_names == ("red#1",) and data.face_groups.tolist() == [0, 0, 0]


def test_usemtl_groups_are_recorded_per_triangle(tmp_path):
    text = SQUARE + "f 1 2 3\nusemtl a\nf 1 2 3 4\nusemtl b\nf 2 6 3\nusemtl a\nf 1 2 3 4 5\n"
    load(tmp_path, text)
    data = _obj._read_obj(tmp_path / "m.obj")
    assert data.group_names == ("a", "b")
    assert data.face_groups.tolist() == [-1, 0, 0, 1, 0, 0, 0]


def test_all_corner_forms_and_forward_references(tmp_path):
    text = ("f 1/1/1 2/2/1 3/3/1\nf 1//1 3//1 4//1\nf 1/1 2/2 4/3\nf 2 3 4\n"
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0 0\nvt 1\nvn 0 0 2\n")
    mesh = load(tmp_path, text)  # positive indices may point forward, as trimesh allowed
    assert faces(mesh) == [[0, 1, 2], [0, 2, 3], [0, 1, 3], [1, 2, 3]]
    # Not every corner has a normal: the smooth normals, as documented.
    np.testing.assert_allclose(np.asarray(mesh.normals), [[0, 0, 1]] * 4, atol=1e-6)


def test_file_normals_are_per_vertex_when_every_corner_has_one(tmp_path):
    text = TRI + "v 5 5 5\nvn 0 0 3\nvn 0 0 1\nf 1//1 2//2 3//1\n"  # same direction at vertex 1
    mesh = load(tmp_path, text)
    assert faces(mesh) == [[0, 1, 2]]
    # Vertex 4 is in no face: zero, not made up.
    np.testing.assert_allclose(np.asarray(mesh.normals), [[0, 0, 1]] * 3 + [[0, 0, 0]], atol=1e-7)


def test_a_vertex_whose_corners_give_different_normals_is_split(tmp_path):
    # A crease: vertices 2 and 3 are shared by faces with normals +z and +x. trimesh
    # (maintain_order) gave each vertex the *median of the normal indices* at its corners.
    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 1 0 -1\nvn 0 0 1\nvn 1 0 0\nvn 0 0 1\n"
            "f 1//1 2//1 3//3\nf 2//2 4//2 3//2\n")
    mesh = load(tmp_path, text)
    v, n = np.asarray(mesh.vertices), np.asarray(mesh.normals)
    assert faces(mesh) == [[0, 1, 2], [4, 3, 5]]  # copies of vertices 2 and 3 (0-based 1, 2)
    np.testing.assert_array_equal(v, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 0, -1], [1, 0, 0], [1, 1, 0]])
    np.testing.assert_allclose(n, [[0, 0, 1], [0, 0, 1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0]])


def test_huge_and_tiny_file_normals_keep_their_direction(tmp_path):
    text = TRI + "vn 1e300 1e300 0\nvn 1e-300 0 0\nvn 0 0 0\nf 1//1 2//2 3//3\n"
    n = np.asarray(load(tmp_path, text).normals)
    np.testing.assert_allclose(n, [[2 ** -0.5, 2 ** -0.5, 0], [1, 0, 0], [0, 0, 0]], atol=1e-7)


# The shipped meshes read exactly as trimesh read them (before issue 13): vertex order,
# face order and normals. Pinned from the trimesh-based loader.
SHIPPED = {  # name: sha256 of the vertices (float64) and faces (int32), two sums of the normals
    "spot.obj": ("00dc75c2ae1774e2", "f829b0da180fc434",
                 [-0.0356, 117.5779, 189.125], [-66.3479, 344.5372, 598.1852]),
    "stanford-bunny.obj": ("c94c8c65f2a29d7e", "8861000782218157",
                           [107.2674, 1164.1629, 709.1115], [297.2685, 3564.6886, 2176.3536]),
    "suzanne.obj": ("5562d3ff676636a1", "42e52cbdc393a630",
                    [0.0, -14.1498, 207.5713], [-1.4599, -37.6255, 619.8073]),
    "teapot.obj": ("651154672e5b3943", "be1e31b4c0c36c88",
                   [25.5944, 285.6038, -4.1496], [91.6669, 829.0402, 3.6904]),
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_meshes_read_as_before(name):
    vertices_hash, faces_hash, normal_sum, weighted_sum = SHIPPED[name]
    data = _obj._read_obj(jp.example_path(f"meshes/{name}"))
    digest = lambda a: hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]
    assert digest(data.vertices.astype(np.float64)) == vertices_hash
    assert digest(data.faces.astype(np.int32)) == faces_hash
    n = data.normals if data.normals is not None else jp.smooth_normals(data.vertices, data.faces)
    np.testing.assert_allclose(n.sum(0), normal_sum, atol=2e-4)
    np.testing.assert_allclose((n * (np.arange(len(n)) % 7)[:, None]).sum(0), weighted_sum, atol=2e-4)


# --- Fuzzing -------------------------------------------------------------------------------

def _mostly(good, bad, one_in):
    """`good`, or `bad` about one time in `one_in` (st.one_of does not weight its choices;
    and hypothesis favours the ends of a range, so `bad` is drawn from its middle)."""
    return st.integers(0, one_in).flatmap(lambda i: bad if i == 1 else good)


_NUMBER = _mostly(
    st.one_of(st.integers(-3, 3).map(str), st.floats(-10, 10).map(repr)),
    st.one_of(st.floats().map(repr), st.sampled_from(
        ["1e400", "-1e39", "nan", "inf", "1_0", "\u0661", "0x1", ".5", "5.", "+1", "--1", "1e-320"])),
    20,
)
_INDEX = _mostly(
    st.integers(1, 3).map(str),  # in range once the file has 3 elements
    _mostly(st.integers(-6, 6).filter(bool).map(str),
            st.sampled_from(["0", "99999999999999999999", "1.5", "a", "\u0662", "-0", "+2"]), 5),
    4,
)
_FORM = _mostly(
    _mostly(st.just("{v}"), st.sampled_from(["{v}/{t}", "{v}//{n}", "{v}/{t}/{n}"]), 2),
    st.sampled_from(["1//", "1/", "/1", "1/2/3/4"]),
    20,
)
_CORNERS = st.builds(
    lambda form, refs: [form.format(v=a, t=b, n=c) for a, b, c in refs],
    _FORM, st.lists(st.tuples(_INDEX, _INDEX, _INDEX), min_size=3, max_size=6),
)  # one form per face, as files write them (mixed forms come from the bad lines)
_ELEMENT = _mostly(
    st.builds(lambda xs: "v " + " ".join(xs), st.lists(_NUMBER, min_size=3, max_size=3)),
    st.one_of(st.builds(lambda xs: "vn " + " ".join(xs), st.lists(_NUMBER, min_size=3, max_size=3)),
              st.builds(lambda xs: "vt " + " ".join(xs), st.lists(_NUMBER, min_size=2, max_size=2))),
    3,
)
_GOOD_LINE = st.one_of(
    _ELEMENT,
    st.builds(lambda cs: "f " + " ".join(cs), _CORNERS),
    st.sampled_from(["# comment", "", "o x", "g a b", "s off", "usemtl m", "mtllib a.mtl", "l 1 2",
                     "f 1 2 3 # c", "f 1 2 \\", "v 0 0 0 \\", "v 1 2 3 1", "v 1 2 3 0.5 0.5 0.5"]),
)
# Files: elements, then other lines, sometimes shuffled together (negative indices then
# count back over fewer elements).
_GOOD_LINES = st.tuples(st.lists(_ELEMENT, min_size=3, max_size=8),
                        st.lists(_GOOD_LINE, min_size=1, max_size=8))
_GOOD_LINES = _GOOD_LINES.flatmap(lambda t: _mostly(st.just(t[0] + t[1]), st.permutations(t[0] + t[1]), 3))
_BAD_LINE = st.one_of(
    st.builds(lambda k, xs: " ".join([k] + xs), st.sampled_from(["v", "vn", "vt", "f"]),
              st.lists(st.one_of(_NUMBER, _INDEX), max_size=8)),
    st.sampled_from(["usemtl", "curv 0 1 1 2", "bogus 1 2", "\\", "f", "f 1 2", "V 1 2 3"]),
    st.text(max_size=12),
    st.binary(max_size=12).map(lambda b: b.decode("latin-1")),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lines=_GOOD_LINES, bad=_mostly(st.just([]), st.lists(_BAD_LINE, min_size=1, max_size=1), 2),
       at=st.integers(0, 16), newline=st.sampled_from(["\n", "\r\n", "\r"]),
       raw=_mostly(st.just(b""), st.binary(max_size=4), 4), where=st.integers(0, 2000))
def test_fuzzed_obj_text_gives_a_valid_mesh_or_a_mesh_error(tmp_path_factory, lines, bad, at, newline, raw,
                                                             where):
    # Mostly valid lines with at most one bad one, so that many files get through to the
    # index and normal checks (and some to a mesh), plus raw bytes in some.
    data = newline.join(lines[:at] + bad + lines[at:]).encode("utf-8", "surrogatepass")
    data = data[:where] + raw + data[where:]  # raw bytes anywhere, not only at line starts
    path = tmp_path_factory.mktemp("fuzz") / "f.obj"
    path.write_bytes(data)
    try:
        mesh = jp.load_obj(path)
    except jp.MeshError as e:
        msg = str(e)
        assert msg.startswith(str(path) + ":") and "\n" not in msg and "\r" not in msg, msg
        return
    v, f, n = np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.normals)
    assert np.all(np.isfinite(v)) and v.shape[1:] == (3,)
    assert f.dtype == np.int32 and f.shape[1:] == (3,) and len(f) > 0
    assert f.min() >= 0 and f.max() < len(v)
    length = np.linalg.norm(n, axis=1)
    assert n.shape == v.shape and np.all((np.abs(length - 1) < 1e-5) | (length == 0))


@st.composite
def _valid_obj(draw):
    """A valid OBJ polygon mesh written in random styles, and the (vertices, faces) it holds."""
    n = draw(st.integers(3, 9))
    vertices = np.array(draw(st.lists(st.lists(st.integers(-50, 50), min_size=3, max_size=3),
                                      min_size=n, max_size=n)), dtype=np.float64) / 4
    polygons = draw(st.lists(st.lists(st.integers(0, n - 1), min_size=3, max_size=6), min_size=1, max_size=6))
    lines, defined = [], 0
    for p in polygons:
        while defined < n and draw(st.booleans()):  # vertices interleaved with faces
            x, y, z = vertices[defined]
            lines.append(f"v {float(x)!r} {y} {z:.6e}")
            defined += 1
        refs = [str(i + 1) if i >= defined or draw(st.booleans()) else str(i - defined) for i in p]
        form = draw(st.sampled_from(["{}", "{}/1", "{}/1/1", "{}//1"]))
        end = draw(st.sampled_from(["", " # c", "  "]))
        lines.append("f " + " ".join(form.format(r) for r in refs) + end)
        lines.append(draw(st.sampled_from(["", "# c", "g x", "usemtl m", "s 1"])))
    lines += [f"v {x} {y} {z}" for x, y, z in vertices[defined:]] + ["vt 0 0", "vn 0 0 1"]
    expected = [[p[0], p[k], p[k + 1]] for p in polygons for k in range(1, len(p) - 1)]
    return "\n".join(lines) + "\n", vertices, expected


@settings(max_examples=100, deadline=None)
@given(case=_valid_obj())
def test_valid_files_read_back_exactly(tmp_path_factory, case):
    text, vertices, expected = case
    path = tmp_path_factory.mktemp("valid") / "v.obj"
    path.write_text(text)
    data = _obj._read_obj(path)
    assert data.faces.tolist() == expected
    np.testing.assert_array_equal(data.vertices, vertices)
    if data.normals is not None:  # every corner wrote '//1' or '/1/1': the one normal, +z
        used = np.isin(np.arange(len(vertices)), data.faces)
        np.testing.assert_array_equal(data.normals, np.where(used[:, None], [0.0, 0.0, 1.0], 0.0))


TRIANGLE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)


def _with_nan(row, col):
    v = TRIANGLE.copy()
    v[row, col] = np.nan
    return v


@pytest.mark.parametrize("kwargs,message", [
    # NumPy and JAX indexing would draw vertex 2 for -1, and clamp 3 to vertex 2: no error.
    ({"faces": [[0, 1, -1]]}, r"face 0 has vertex index -1, outside \[0, 3\) for 3 vertices"),
    ({"faces": [[0, 1, 2], [0, 1, 3]]}, r"face 1 has vertex index 3, outside \[0, 3\)"),
    ({"faces": [[0, 1, 2.5]]}, r"face 0 has index .*2\.5.*, not a whole number"),
    ({"vertices": _with_nan(1, 2)}, r"vertex 1 is not a finite float32 position \(component 2: nan\)"),
    ({"vertices": TRIANGLE * [1, 1e39, 1]}, r"vertex 2 is not a finite float32 position \(component 1: 1e\+39\)"),
    ({"normals": _with_nan(2, 0)}, r"normal 2 is not finite in float32 \(component 0: nan\)"),
    ({"face_material": [-1]}, r"face_material: face 0 has material index .*-1.*, not a whole number >= 0"),
])
def test_mesh_values_that_cannot_be_drawn_are_errors_naming_the_entry(kwargs, message):
    args = {"vertices": TRIANGLE, "faces": [[0, 1, 2]], **kwargs}
    with pytest.raises(ValueError, match=message):
        jp.Mesh(**args)


def test_whole_float_indices_are_accepted_and_a_traced_mesh_is_not_checked():
    import jax
    mesh = jp.Mesh(TRIANGLE, np.array([[0.0, 1.0, 2.0]]))
    assert mesh.faces.dtype == np.int32 and mesh.faces.tolist() == [[0, 1, 2]]
    # Inside jit the values are unknown: the constructor builds the mesh as before.
    out = jax.jit(lambda v: jp.Mesh(v, mesh.faces, mesh.normals).vertices.sum())(mesh.vertices)
    assert float(out) == 2.0


def test_a_face_material_the_scene_does_not_have_is_a_scene_error():
    base = jp.load_scene(jp.example_path("spot.json"))
    with pytest.raises(jp.SceneError, match="the scene has one material"):
        base.replace(mesh=jp.Mesh(TRIANGLE, [[0, 1, 2]], face_material=[0]))
    box = jp.load_scene(jp.example_path("cornell-box.json"))
    m = len(box.material_names)
    bad = np.asarray(box.mesh.face_material).copy()
    bad[3] = m
    with pytest.raises(jp.SceneError, match=f"names material {m}, but the scene has {m} materials"):
        box.replace(mesh=jp.Mesh(box.mesh.vertices, box.mesh.faces, box.mesh.normals, bad))
