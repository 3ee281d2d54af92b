"""Triangle meshes: the `Mesh` pytree, OBJ loading and the lecture's smooth vertex normals."""

from __future__ import annotations

import os

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._arrays import as_float, as_int32


class MeshError(ValueError):
    """A mesh file that cannot be used: missing, unreadable, empty or with bad indices."""


class Mesh(eqx.Module):
    """A triangle mesh in world coordinates.

    Fields:
        vertices: (V, 3) float, world-space positions.
        faces: (F, 3) int, vertex indices per triangle, in the winding the file gives
            (counter-clockwise in window coordinates is front-facing, as glFrontFace(GL_CCW)).
        normals: (V, 3) float, per-vertex normals in world space (unit, or zero where a
            vertex has no defined normal).
    """

    vertices: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    normals: Float[Array, "V 3"]

    def __init__(self, vertices, faces, normals=None):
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
        self.vertices = vertices
        self.faces = faces
        self.normals = normals


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit geometric normals (F, 3) of triangles, by the right-hand rule; zero for zero area."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def smooth_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The lecture's vertex normals: normalize(n_1 + n_2 + ...) over the faces around a vertex.

    Faces are summed per vertex *position*, not per vertex index, so a mesh whose loader
    split vertices at uv seams (the same position listed twice) does not crease there.
    A vertex with no faces, or whose unit face normals cancel, gets the zero normal.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.

    Returns:
        (V, 3) float64 normals, unit or zero.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    _, position_id = np.unique(vertices, axis=0, return_inverse=True)
    position_id = position_id.reshape(-1)
    fn = face_normals(vertices, faces)
    acc = np.zeros((position_id.max(initial=-1) + 1, 3))
    for corner in range(3):
        np.add.at(acc, position_id[faces[:, corner]], fn)
    n = acc[position_id]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)


def _face_arities(path: str) -> list[int]:
    # trimesh splits a quad (0,1,2,3) into (0,1,2),(2,3,0); OpenGL's GL_POLYGON / a fan from
    # the first vertex gives (0,1,2),(0,2,3). Same diagonal, but the second triangle's last
    # (provoking) vertex differs, which matters for flat shading. The arities let us rotate
    # those triangles back; everything else is trimesh's parse.
    arities = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("f ") or line.startswith("f\t"):
                arities.append(len(line.split()) - 1)
    return arities


def load_obj(path: str | os.PathLike) -> Mesh:
    """Load a Wavefront OBJ file into a `Mesh`.

    Polygons are fan-triangulated from their first vertex, in file order. Normals given
    in the file (`v//vn`, `v/vt/vn`) are used; otherwise the smooth normals of
    `smooth_normals` are computed.

    Raises:
        MeshError: naming the file, if it is missing, unreadable, has no triangles, or has
            face indices out of range.
    """
    import trimesh.exchange.obj

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise MeshError(f"{path}: mesh file not found")
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            loaded = trimesh.exchange.obj.load_obj(
                fh, maintain_order=True, skip_materials=True, group_material=False
            )
        arities = _face_arities(path)
    except IndexError as e:  # trimesh indexes the vertex array with the face indices
        raise MeshError(f"{path}: face index out of range ({e})") from None
    except Exception as e:  # trimesh raises many kinds; the user needs the file named
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    geometries = list(loaded.get("geometry", {}).values()) or [loaded]
    if len(geometries) != 1 or "faces" not in geometries[0]:
        if len(geometries) > 1:
            raise MeshError(f"{path}: {len(geometries)} objects in one file; expected one mesh")
        raise MeshError(f"{path}: no faces found (an empty mesh)")
    g = geometries[0]
    vertices = np.asarray(g.get("vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(g["faces"], dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(f"{path}: no faces found (an empty mesh)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(
            f"{path}: face index out of range (indices {faces.min()}..{faces.max()} "
            f"for {len(vertices)} vertices)"
        )
    if not np.all(np.isfinite(vertices)):
        raise MeshError(f"{path}: vertex coordinates that are not finite numbers")
    faces = _fan_order(faces, arities)
    normals = g.get("vertex_normals")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != vertices.shape or not np.all(np.isfinite(normals)):
            normals = None
    if normals is None:
        normals = smooth_normals(vertices, faces)
    else:
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 1e-12)
    return Mesh(vertices, faces, normals)


def _fan_order(faces: np.ndarray, arities: list[int]) -> np.ndarray:
    expected = sum(max(a - 2, 0) for a in arities)
    if expected != len(faces):
        return faces  # trimesh dropped or added faces; leave its order alone
    faces = faces.copy()
    start = 0
    for a in arities:
        if a == 4:
            # trimesh's (2, 3, 0) -> the fan's (0, 2, 3): a rotation, so winding is kept.
            faces[start + 1] = faces[start + 1][[2, 0, 1]]
        start += max(a - 2, 0)
    return faces
