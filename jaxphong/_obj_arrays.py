"""An OBJ file's arrays as a scene draws them (`obj_arrays`): the parse of `_obj_read`,
vertices copied per material group, and smooth normals where the file gives none, in
NumPy only: the command line reads a scene's meshes with it before JAX is loaded, and
`jaxphong._obj` makes the `Mesh` of it."""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from ._file_identity import file_identity as _identity
from ._obj_read import _checked, _read_obj, _split_vertices, check_obj, library_paths


class ObjArrays(NamedTuple):
    """An OBJ file's mesh as host arrays, with its material groups.

    Fields:
        vertices: (V, 3) float64; faces: (F, 3) int64; normals: (V, 3) float64, unit or zero.
        face_material: (F,) int64 the group of each triangle (0..G-1, G for faces before
            any `usemtl`, when there are such), or None (no groups, or not asked for).
        texcoords: (T, 2) float64 and face_texcoords: (F, 3) int64, or None.
        vertex_colors: (V, 3) float64, or None.
        names: the G group names, in order of first use ("" last for the faces before any
            `usemtl`); () without groups.
        mtllibs: (line, path) of each material library the file names, resolved against
            its folder.
        lines: the line of each name's first `usemtl` (0 for "").
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    face_material: np.ndarray | None
    texcoords: np.ndarray | None
    face_texcoords: np.ndarray | None
    vertex_colors: np.ndarray | None
    names: tuple = ()
    mtllibs: tuple = ()
    lines: tuple = ()


# Arrays made by `obj_arrays(..., keep=True)` (the command line's check), each kept until
# the next `obj_arrays` of the same unchanged file takes it: a file is read once.
_kept: dict = {}


def obj_arrays(path: str | os.PathLike, groups: bool, keep: bool = False) -> ObjArrays:
    """The arrays of an OBJ file: one mesh (`groups` False: `load_obj`) or split by its
    `usemtl` groups (`load_obj_groups`: vertices shared by faces of different groups are
    copied, see `_split_by_group`, and smooth normals, where the file gives none, are
    summed within each group). `keep`: also keep them for the next call. Raises MeshError."""
    path = os.fsdecode(path)
    key = (_identity(path), groups)
    if key in _kept:
        return _kept[key] if keep else _kept.pop(key)
    data = check_obj(path) if keep else _read_obj(path)
    out = _arrays(path, data, groups)
    if keep:
        _checked.pop(key[0], None)  # (the parse is in `out` now)
        if key[0] is not None and key[0] == _identity(path):
            _kept[key] = out
    return out


def _arrays(path: str, data, groups: bool) -> ObjArrays:
    libs = library_paths(path, data)
    names, lines = tuple(data.group_names), tuple(data.group_lines)
    if not groups or not names:
        normals = data.normals if data.normals is not None else smooth_normals(data.vertices, data.faces)
        return ObjArrays(data.vertices, data.faces, normals, None, data.texcoords, data.face_texcoords,
                         data.vertex_colors, (), libs, ())
    face_groups = np.asarray(data.face_groups, np.int64)
    if np.any(face_groups < 0):  # faces before the first usemtl: a group of their own, last
        face_groups = np.where(face_groups < 0, len(names), face_groups)
        names, lines = names + ("",), lines + (0,)
    vertices, normals, faces, vertex_group, copies = _split_by_group(data.vertices, data.normals, data.faces,
                                                                     face_groups)
    if normals is None:
        normals = smooth_normals(vertices, faces, vertex_group)
    colors = None if data.vertex_colors is None else np.concatenate([data.vertex_colors, data.vertex_colors[copies]])
    return ObjArrays(vertices, faces, normals, face_groups, data.texcoords, data.face_texcoords, colors,
                     names, libs, lines)


def _split_by_group(vertices, normals, faces, face_groups):
    """Copy each vertex used by faces of several groups, one copy per further group
    (`_split_vertices`).

    OpenGL draws an OBJ's material groups one after another, lighting a shared vertex
    once per group's material; a renderer that lights each vertex once (gouraud) needs a
    vertex per (vertex, group).

    Args:
        vertices, normals: (V, 3) (normals may be None); faces: (F, 3); face_groups: (F,).

    Returns:
        vertices (V', 3), normals (V', 3) or None, faces (F, 3), vertex_group (V',) (the
        group of each vertex; -2 for a vertex no face uses), copies (V' - V,) the
        original vertex of each copy.
    """
    corner_g = np.repeat(face_groups, 3)
    corner_new, pair_new, pair_corner, copies = _split_vertices(faces.reshape(-1), corner_g[:, None],
                                                                len(vertices))
    vertices = np.concatenate([vertices, vertices[copies]])
    if normals is not None:
        normals = np.concatenate([normals, normals[copies]])
    vertex_group = np.full(len(vertices), -2, dtype=np.int64)
    vertex_group[pair_new] = corner_g[pair_corner]
    return vertices, normals, corner_new.reshape(-1, 3), vertex_group, copies


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit geometric normals (F, 3) of triangles, by the right-hand rule; zero for zero area."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def smooth_normals(vertices: np.ndarray, faces: np.ndarray, vertex_group=None) -> np.ndarray:
    """The lecture's vertex normals: normalize(n_1 + n_2 + ...) over the faces around a vertex.

    Faces are summed per vertex *position*, not per vertex index, so a mesh whose loader
    split vertices at uv seams (the same position listed twice) does not crease there.
    A vertex with no faces, or whose unit face normals cancel, gets the zero normal.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
        vertex_group: optional (V,) int: sum only over faces of the vertex's own group
            (an OBJ's material groups: walls of a box that meet at an edge keep their own
            normals, and each group is smooth within itself).

    Returns:
        (V, 3) float64 normals, unit or zero.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    key = vertices if vertex_group is None else np.column_stack([vertices, np.asarray(vertex_group, np.float64)])
    _, position_id = np.unique(key, axis=0, return_inverse=True)
    position_id = position_id.reshape(-1)
    fn = face_normals(vertices, faces)
    acc = np.zeros((position_id.max(initial=-1) + 1, 3))
    for corner in range(3):
        np.add.at(acc, position_id[faces[:, corner]], fn)
    n = acc[position_id]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)
