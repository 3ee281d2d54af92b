"""Writing a triangle mesh as a Wavefront OBJ file (reading one is `jaxphong._obj`)."""

from __future__ import annotations

import numpy as np


def obj_text(vertices, normals, faces, face_material=None, names=("material",), mtllib: str | None = None,
             header: str = "written by jaxphong", texcoords=None, face_texcoords=None, vertex_colors=None) -> str:
    """A Wavefront OBJ of a triangle mesh: `v` and `vn` per vertex (one normal index per
    vertex index), `f v//vn` per triangle in order, and `usemtl NAME` before each run of
    triangles of one material (`names[face_material]`), `mtllib` naming a material
    library when given. Numbers are written with 9 significant digits, so that float32
    values read back exactly.

    Args:
        vertices: (V, 3) positions.
        normals: (V, 3), one per vertex.
        faces: (F, 3) vertex indices, 0-based.
        face_material: (F,) int indices into `names`, or None (every face `names[0]`).
        names: the material names.
        mtllib: the material library to name (`mtllib NAME`), or None.
        header: the comment on the first line.
        texcoords: (T, 2) texture coordinates, written as `vt`, or None.
        face_texcoords: (F, 3) 0-based indices into `texcoords` (with them), written as
            `f v/vt/vn`.
        vertex_colors: (V, 3) or (V, 4), written as `v x y z r g b` (alpha is not kept:
            the format has none), or None.
    """
    fmt = lambda tag, rows: "\n".join(f"{tag} {a:.9g} {b:.9g} {c:.9g}" for a, b, c in np.asarray(rows, np.float64).tolist())
    faces = np.asarray(faces, np.int64) + 1
    face_material = np.zeros(len(faces), np.int64) if face_material is None else np.asarray(face_material)
    out = [f"# {header}"] + ([f"mtllib {mtllib}"] if mtllib else [])
    if vertex_colors is None:
        out.append(fmt("v", vertices))
    else:
        rows = np.column_stack([np.asarray(vertices, np.float64), np.asarray(vertex_colors, np.float64)[:, :3]])
        out.append("\n".join("v " + " ".join(f"{x:.9g}" for x in r) for r in rows.tolist()))
    out.append(fmt("vn", normals))
    if texcoords is not None:
        out.append("\n".join(f"vt {a:.9g} {b:.9g}" for a, b in np.asarray(texcoords, np.float64).tolist()))
        uv = np.asarray(face_texcoords, np.int64) + 1
    starts = np.flatnonzero(np.r_[True, face_material[1:] != face_material[:-1]]) if len(faces) else []
    ends = np.r_[starts[1:], len(faces)] if len(faces) else []
    for a, b in zip(starts, ends):
        out.append(f"usemtl {names[int(face_material[a])]}")
        if texcoords is None:
            out.append("\n".join(f"f {i}//{i} {j}//{j} {k}//{k}" for i, j, k in faces[a:b].tolist()))
        else:
            out.append("\n".join(f"f {i}/{p}/{i} {j}/{q}/{j} {k}/{r}/{k}"
                                  for (i, j, k), (p, q, r) in zip(faces[a:b].tolist(), uv[a:b].tolist())))
    return "\n".join(out) + "\n"
