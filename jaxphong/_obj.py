"""Wavefront OBJ files: reading them into a `Mesh` (with their `usemtl` groups; the parser
is `jaxphong._obj_read`), and writing one. The renderer's pipeline never imports this
module: file formats are read at the boundary, and the rasteriser sees only arrays."""

from __future__ import annotations

import os
from typing import NamedTuple

from ._mesh import Mesh
from ._obj_arrays import _split_by_group as _split_by_group  # (the arrays, NumPy only)
from ._obj_arrays import obj_arrays
from ._obj_read import _read_obj as _read_obj  # (the parser, NumPy only)
from ._obj_read import _read_text, _statements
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
    a = obj_arrays(path, groups=False)
    return Mesh(a.vertices, a.faces, a.normals, None, a.texcoords, a.face_texcoords, a.vertex_colors)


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
    a = obj_arrays(path, groups=True)
    return ObjGroups(Mesh(a.vertices, a.faces, a.normals, a.face_material, a.texcoords, a.face_texcoords,
                          a.vertex_colors), a.names, a.mtllibs, a.lines)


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
