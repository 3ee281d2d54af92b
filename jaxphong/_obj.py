"""Wavefront OBJ files: reading them into a `Mesh` (with their `usemtl` groups; the parser
is `jaxphong._obj_read`), and writing one. The renderer's pipeline never imports this
module: file formats are read at the boundary, and the rasteriser sees only arrays."""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from ._mesh import Mesh, smooth_normals
from ._obj_read import _read_obj as _read_obj  # (the parser, NumPy only)
from ._obj_read import _read_text, _split_vertices, _statements, library_paths
from ._obj_write import obj_text as obj_text  # (written where it was always imported from)


def load_obj(path: str | os.PathLike) -> Mesh:
    """Load a Wavefront OBJ polygon mesh into a `Mesh`.

    Reads `v` (x y z, optionally w (ignored) or r g b: `Mesh.vertex_colors` when every
    vertex gives one), `vn`, `vt` (`Mesh.texcoords` and `face_texcoords` when every face
    corner gives one; u [v [w]], v = 0 when absent, w ignored) and `f` with corners
    `v`, `v/vt`, `v//vn` or `v/vt/vn`; indices count from 1, or back from -1 (the latest
    element before the line). Comments, `\\` line continuations, and o/g/s/mtllib/usemtl
    and point or line statements are allowed and change nothing; all faces form one mesh.

    Polygons are fan-triangulated from their first vertex, in file order: (0,1,2),(0,2,3),...
    as GL_POLYGON draws them. Normals given in the file (`v//vn`, `v/vt/vn`) are used when
    every face corner has one (a vertex whose corners give different normals is copied, one
    copy per normal, as OpenGL would draw them; vertices no face uses get the zero normal);
    otherwise the smooth normals of `smooth_normals` are computed.

    Raises:
        MeshError: "path: problem" or "path:LINE: problem", if the file is missing, is not a
            readable regular file, has no faces, or has anything that is not a valid
            polygon-mesh statement: a malformed or non-finite number, a face with fewer
            than 3 vertices, an index that is 0 or out of range, curves or surfaces.
    """
    data = _read_obj(path)
    normals = data.normals
    if normals is None:
        normals = smooth_normals(data.vertices, data.faces)
    return Mesh(data.vertices, data.faces, normals, None, data.texcoords, data.face_texcoords, data.vertex_colors)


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


class ObjGroups(NamedTuple):
    """An OBJ file read with its material groups (`load_obj_groups`).

    Fields:
        mesh: the `Mesh`, its `face_material` the group of each triangle (0..G-1, and G for
            faces before any `usemtl`, when there are such), or None without `usemtl`.
        names: the G group names (the `usemtl` names), in order of first use; "" last
            for the faces before any `usemtl`.
        mtllibs: (line, path) of each material library the file names, paths resolved
            against the OBJ's directory.
        lines: the line of each name's first `usemtl` (0 for "").
    """

    mesh: Mesh
    names: tuple
    mtllibs: tuple
    lines: tuple


def load_obj_groups(path: str | os.PathLike) -> ObjGroups:
    """`load_obj`, keeping each face's `usemtl` group (for a scene of several materials).

    Vertices shared by faces of different groups are copied (see `_split_by_group`), and
    smooth normals (when the file gives none) are summed within each group: walls of a
    box meeting at an edge keep their own normals.
    """
    data = _read_obj(path)
    groups = np.asarray(data.face_groups, np.int64)
    names = tuple(data.group_names)
    lines = tuple(data.group_lines)
    libs = library_paths(path, data)
    if not names:
        normals = data.normals if data.normals is not None else smooth_normals(data.vertices, data.faces)
        return ObjGroups(Mesh(data.vertices, data.faces, normals, None, data.texcoords, data.face_texcoords,
                              data.vertex_colors), (), libs, ())
    if np.any(groups < 0):  # faces before the first usemtl: a group of their own, last
        groups = np.where(groups < 0, len(names), groups)
        names, lines = names + ("",), lines + (0,)
    vertices, normals, faces, vertex_group, copies = _split_by_group(data.vertices, data.normals, data.faces, groups)
    if normals is None:
        normals = smooth_normals(vertices, faces, vertex_group)
    colors = None if data.vertex_colors is None else np.concatenate([data.vertex_colors, data.vertex_colors[copies]])
    return ObjGroups(Mesh(vertices, faces, normals, groups, data.texcoords, data.face_texcoords, colors),
                     names, libs, lines)


def mtllib_paths(path: str | os.PathLike) -> list[str]:
    """The material libraries an OBJ file names (`mtllib`), resolved against its folder,
    as `load_obj_groups` reads them, without reading the rest of the file: the files a
    command must never write over. Raises MeshError for a file that cannot be read."""
    base = os.path.dirname(os.path.abspath(os.fsdecode(path)))
    found = []
    for _, text in _statements(_read_text(os.fsdecode(path))):
        words = text.split()
        if words and words[0] == "mtllib":
            found += [os.path.join(base, name) for name in words[1:]]
    return found
