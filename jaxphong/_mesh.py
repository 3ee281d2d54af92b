"""Triangle meshes: the `Mesh` pytree, the lecture's smooth vertex normals, and placing a
mesh in the world. Reading and writing OBJ files is `jaxphong._obj`."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float, Int

from ._arrays import as_float, as_int32, float_dtype, is_traced
from ._errors import MeshError as MeshError
from ._model_matrix import model_matrix as model_matrix  # (NumPy only: scene files are checked before JAX loads)
from ._model_matrix import transform_mesh as transform_mesh
from ._obj_arrays import face_normals as face_normals, smooth_normals as smooth_normals


class Mesh(eqx.Module):
    """A triangle mesh in world coordinates.

    Fields:
        vertices: (V, 3) float, world-space positions.
        faces: (F, 3) int, vertex indices per triangle, in the winding the file gives
            (counter-clockwise in window coordinates is front-facing, as glFrontFace(GL_CCW)).
        normals: (V, 3) float, per-vertex normals in world space (unit, or zero where a
            vertex has no defined normal).
        face_material: (F,) int, which of the scene's materials each triangle has, or None
            (every triangle has the scene's one material). In gouraud shading a vertex is
            lit once, with one material, so the faces around it must share theirs (OBJ
            files are split so by `load_obj_groups`).
        texcoords: (T, 2) float texture coordinates (s, t) (an OBJ's `vt`; s = 0 is the
            left of the picture, t = 0 its bottom), or None.
        face_texcoords: (F, 3) int, the texture coordinates of each triangle's corners
            (indices into `texcoords`, face-varying as an OBJ's `f v/vt`), or None; given
            together with `texcoords`.
        vertex_colors: (V, 4) float RGBA per vertex (an OBJ's `v x y z r g b`; (V, 3) is
            taken with alpha 1), or None. Drawn as glColorMaterial(GL_FRONT_AND_BACK,
            GL_AMBIENT_AND_DIFFUSE): each vertex's colour replaces the material's ambient
            and diffuse (and so the result's alpha).

    Raises ValueError, naming the entry, for a wrong shape, a position or normal that is
    not finite, a face index that is not a whole number in [0, V), or a negative
    material index (values are checked when they are concrete, not inside `jit`).
    """

    vertices: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    normals: Float[Array, "V 3"]
    face_material: Int[Array, " F"] | None
    texcoords: Float[Array, "T 2"] | None = None
    face_texcoords: Int[Array, "F 3"] | None = None
    vertex_colors: Float[Array, "V 4"] | None = None

    def __init__(self, vertices, faces, normals=None, face_material=None, texcoords=None,
                 face_texcoords=None, vertex_colors=None):
        if not is_traced((vertices, faces, normals, face_material)):
            _check_values(vertices, faces, normals, face_material)
        vertices = as_float(vertices)
        faces = as_int32(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"Mesh vertices must have shape (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"Mesh faces must have shape (F, 3), got {faces.shape}")
        if normals is None:
            normals = smooth_normals(np.asarray(vertices), np.asarray(faces))
        normals = as_float(normals, vertices.dtype)
        if normals.shape != vertices.shape:
            raise ValueError(
                f"Mesh normals must have the vertices' shape {vertices.shape}, got {normals.shape}"
            )
        if face_material is not None:
            face_material = as_int32(face_material)
            if face_material.shape != (faces.shape[0],):
                raise ValueError(f"Mesh face_material must have shape (F,) = ({faces.shape[0]},), "
                                 f"got {face_material.shape}")
        self.vertices = vertices
        self.faces = faces
        self.normals = normals
        self.face_material = face_material
        self.texcoords, self.face_texcoords = _texcoord_fields(texcoords, face_texcoords, faces.shape[0])
        self.vertex_colors = _color_field(vertex_colors, vertices)


def _texcoord_fields(texcoords, face_texcoords, n_faces: int):
    """(T, 2) float and (F, 3) int32 texture coordinates of a `Mesh`, checked: ValueError
    for one given without the other, a wrong shape, a value that is not finite or an
    index outside [0, T) (values only when concrete)."""
    if texcoords is None and face_texcoords is None:
        return None, None
    if texcoords is None or face_texcoords is None:
        raise ValueError("Mesh texcoords and face_texcoords are given together (or neither)")
    concrete = not is_traced((texcoords, face_texcoords))
    texcoords, face_texcoords = as_float(texcoords), as_int32(face_texcoords)
    if texcoords.ndim != 2 or texcoords.shape[1] != 2 or texcoords.shape[0] < 1:
        raise ValueError(f"Mesh texcoords must have shape (T, 2), T >= 1, got {texcoords.shape}")
    if face_texcoords.shape != (n_faces, 3):
        raise ValueError(f"Mesh face_texcoords must have the faces' shape ({n_faces}, 3), got {face_texcoords.shape}")
    if concrete:
        t, ft = np.asarray(texcoords), np.asarray(face_texcoords)
        if not np.all(np.isfinite(t)):
            i, j = _first_bad(~np.isfinite(t))
            raise ValueError(f"Mesh texcoords: texture coordinate {i} is not finite (component {j})")
        outside = (ft < 0) | (ft >= t.shape[0])
        if outside.any():
            i, j = _first_bad(outside)
            raise ValueError(f"Mesh face_texcoords: face {i} has texture coordinate index {int(ft[i, j])}, "
                             f"outside [0, {t.shape[0]})")
    return texcoords, face_texcoords


def _color_field(vertex_colors, vertices):
    """(V, 4) float vertex colours of a `Mesh` ((V, 3) gets alpha 1), or None: ValueError
    for a wrong shape or (when concrete) a value that is not finite."""
    if vertex_colors is None:
        return None
    concrete = not is_traced(vertex_colors)
    c = as_float(vertex_colors, vertices.dtype)
    if c.ndim != 2 or c.shape[0] != vertices.shape[0] or c.shape[1] not in (3, 4):
        raise ValueError(f"Mesh vertex_colors must have shape (V, 3) or (V, 4) with V = {vertices.shape[0]}, "
                         f"got {c.shape}")
    if concrete and not np.all(np.isfinite(np.asarray(c))):
        i, j = _first_bad(~np.isfinite(np.asarray(c)))
        raise ValueError(f"Mesh vertex_colors: vertex {i} has a colour that is not finite (component {j})")
    if c.shape[1] == 3:
        import jax.numpy as jnp
        c = jnp.concatenate([c, jnp.ones((c.shape[0], 1), c.dtype)], axis=1) if not concrete else \
            as_float(np.concatenate([np.asarray(c), np.ones((c.shape[0], 1))], axis=1), c.dtype)
    return c


def _first_bad(bad: np.ndarray) -> tuple:
    return tuple(int(i) for i in np.argwhere(bad)[0])


def _check_values(vertices, faces, normals, face_material) -> None:
    """ValueError naming the first entry of a concrete mesh that cannot be drawn as
    meant: a position or normal that is not finite, a face index that is not a whole
    number or names no vertex (NumPy and JAX indexing would wrap -1 to the last vertex,
    or clamp past the end, and draw a different triangle), a negative material index.
    Shapes are checked after conversion, by `Mesh.__init__`."""
    v, f = np.asarray(vertices), np.asarray(faces)
    # Beyond the float type's range is infinite once converted (float32: 3.4e38).
    dtype = np.dtype(float_dtype())
    for field, x, what in (("vertices", v, "vertex {i} is not a finite {dtype} position"),
                           ("normals", None if normals is None else np.asarray(normals),
                            "normal {i} is not finite in {dtype}")):
        if x is not None and x.ndim == 2 and np.issubdtype(x.dtype, np.number):
            bad = ~(np.abs(x) <= np.finfo(dtype).max)
            if bad.any():
                i, j = _first_bad(bad)
                raise ValueError(f"Mesh {field}: {what.format(i=i, dtype=dtype.name)} (component {j}: {x[i, j]})")
    if f.size == 0 or f.ndim != 2:
        return
    if not np.issubdtype(f.dtype, np.integer):  # (integer indices are whole: no pass over them)
        whole = np.isfinite(f) & (f == np.round(f)) if np.issubdtype(f.dtype, np.number) else np.zeros(f.shape, bool)
        if not whole.all():
            i, j = _first_bad(~whole)
            raise ValueError(f"Mesh faces: face {i} has index {f[i, j]!r}, not a whole number")
    n_vertices = v.shape[0] if v.ndim == 2 else 0
    outside = (f < 0) | (f >= n_vertices)
    if outside.any():
        i, j = _first_bad(outside)
        raise ValueError(f"Mesh faces: face {i} has vertex index {int(f[i, j])}, outside [0, {n_vertices}) "
                         f"for {n_vertices} vertices")
    if face_material is not None:
        m = np.asarray(face_material).reshape(-1)
        if np.issubdtype(m.dtype, np.integer):
            bad = m < 0
        else:
            bad = (m < 0) | (m != np.round(m)) if np.issubdtype(m.dtype, np.number) else np.ones(m.shape, bool)
        if bad.any():
            i = _first_bad(bad)[0]
            raise ValueError(f"Mesh face_material: face {i} has material index {m[i]!r}, not a whole number >= 0")
