"""Shape buckets: array sizes rounded up to a short ladder, so that compiled code is reused.

XLA compiles one program per input shape. A new mesh, or a fit whose target covers a few
more pixels, would otherwise compile everything again (seconds, against milliseconds to
run). Padding the counts that vary from problem to problem (triangles, vertices, a fit's
covered pixels) up to the next rung of a fixed ladder makes problems of similar size share
one program, at the price of at most 50% padding (about 20% on average).

The ladder is 2^k and 3 * 2^(k-1) (..., 64, 96, 128, 192, 256, 384, ...), from 16 up.
What is padded is inert by construction:
- padded triangles are degenerate (all three corners vertex 0): zero area, so the
  rasteriser never covers a pixel with them, and they come after the real ones, so face
  indices and OpenGL's first-drawn-wins ties are unchanged;
- padded vertices sit at the first vertex with a zero normal (and a zero colour), and no
  real face uses them; padded texture coordinates are (0, 0) and padded faces read the
  first;
- a fit's padded pixels repeat a real pixel with weight 0, so their residual is exactly 0
  (and so is its derivative).
"""

from __future__ import annotations

import numpy as np

SMALLEST = 16


def bucket_size(n: int) -> int:
    """The smallest rung of the ladder {16, 24, 32, 48, 64, 96, ...} that is >= n."""
    n = int(n)
    if n <= SMALLEST:
        return SMALLEST
    power = 1 << (n - 1).bit_length()  # the power of two >= n
    three_quarters = 3 * power // 4
    return three_quarters if three_quarters >= n else power


def pad_mesh(mesh):
    """`mesh` with its triangle, vertex and texture coordinate counts rounded up to
    `bucket_size`, renders equal.

    Returns the mesh itself when both counts are already on the ladder.
    """
    from .._mesh import Mesh

    n_v, n_f = int(mesh.vertices.shape[0]), int(mesh.faces.shape[0])
    v_to, f_to = bucket_size(n_v), bucket_size(n_f)
    n_t = 0 if mesh.texcoords is None else int(mesh.texcoords.shape[0])
    t_to = bucket_size(n_t) if n_t else 0
    if (v_to, f_to, t_to) == (n_v, n_f, n_t):
        return mesh
    vertices = np.asarray(mesh.vertices)
    normals = np.asarray(mesh.normals)
    faces = np.asarray(mesh.faces)
    vertices = np.concatenate([vertices, np.broadcast_to(vertices[:1], (v_to - n_v, 3))])
    normals = np.concatenate([normals, np.zeros((v_to - n_v, 3), normals.dtype)])
    faces = np.concatenate([faces, np.zeros((f_to - n_f, 3), faces.dtype)])
    face_material = mesh.face_material
    if face_material is not None:  # padded faces cover no pixel: any material will do
        face_material = np.asarray(face_material)
        face_material = np.concatenate([face_material, np.zeros(f_to - n_f, face_material.dtype)])
    texcoords, face_texcoords = mesh.texcoords, mesh.face_texcoords
    if texcoords is not None:  # padded faces read texture coordinate 0; padded ones are (0, 0)
        texcoords = np.asarray(texcoords)
        n_t = texcoords.shape[0]
        texcoords = np.concatenate([texcoords, np.zeros((bucket_size(n_t) - n_t, 2), texcoords.dtype)])
        face_texcoords = np.asarray(face_texcoords)
        face_texcoords = np.concatenate([face_texcoords, np.zeros((f_to - n_f, 3), face_texcoords.dtype)])
    colors = mesh.vertex_colors
    if colors is not None:  # padded vertices: no face uses them
        colors = np.asarray(colors)
        colors = np.concatenate([colors, np.zeros((v_to - n_v, 4), colors.dtype)])
    return Mesh(vertices, faces, normals, face_material, texcoords, face_texcoords, colors)


def pad_scene(scene):
    """`scene` with its mesh padded by `pad_mesh`: renders the same image, and a scene of
    any mesh of similar size reuses the compiled renderer (`jp.jit(jp.render)`)."""
    padded = pad_mesh(scene.mesh)
    return scene if padded is scene.mesh else scene.replace(mesh=padded)
