"""The model matrix of a scene file's `transform` (translate, rotate, scale), and a mesh
placed by it (`transform_mesh`), in NumPy only: scene files are checked with them before
JAX is loaded."""

from __future__ import annotations

import numpy as np


def _cos_sin_deg(angle: float) -> tuple[float, float]:
    """cos and sin of `angle` degrees, exact at multiples of 90 (where np.cos(pi / 2) is
    6e-17, not 0: a quarter turn would shear a mesh by that much)."""
    if float(angle) % 90 == 0:
        quarter = int(float(angle) // 90) % 4
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[quarter]
    a = np.radians(float(angle))
    return float(np.cos(a)), float(np.sin(a))


def model_matrix(translate=(0, 0, 0), rotate_deg=(0, 0, 0), scale=(1, 1, 1)) -> np.ndarray:
    """The (4, 4) float64 model matrix T Rz Ry Rx S: a vertex is scaled first, then
    rotated about the X axis, then about Y, then about Z (fixed world axes, right-handed,
    degrees counter-clockwise looking down the axis; Blender's "XYZ Euler"), then
    translated. The same as glTranslate(t); glRotate(rz, 0,0,1); glRotate(ry, 0,1,0);
    glRotate(rx, 1,0,0); glScale(s), in that order.

    Args:
        translate: (3,) offset, world units.
        rotate_deg: (3,) angles about X, Y, Z, degrees.
        scale: (3,) factors along the object's own X, Y, Z (negative mirrors).
    """
    m = np.diag([*map(float, scale), 1.0])
    for axis, angle in enumerate(rotate_deg):  # X, then Y, then Z: each multiplies from the left
        c, s = _cos_sin_deg(angle)
        i, j = [k for k in range(3) if k != axis]
        r = np.eye(4)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        if axis == 1:  # about Y, z -> x is the positive sense (right-handed)
            r[i, j], r[j, i] = s, -s
        m = r @ m
    m[:3, 3] = np.asarray(translate, np.float64)
    return m


def transform_mesh(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                   matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mesh moved by an affine (4, 4) model matrix, as OpenGL draws it under
    glMultMatrix with GL_NORMALIZE.

    Vertices go by the matrix; normals by the inverse transpose of its upper 3x3, then
    normalised (a zero normal stays zero). A mirroring matrix (negative determinant)
    turns each triangle's winding round, so that its faces stay front-facing outside and
    its right-hand-rule normals point out: corners (0, 1, 2) become (1, 0, 2), the last
    (provoking) vertex kept, as OpenGL draws it with glFrontFace(GL_CW) (what glTF asks of
    renderers for a mirroring node).

    Args:
        vertices: (V, 3) positions; normals: (V, 3); faces: (F, 3) vertex indices.
        matrix: (4, 4) with last row [0, 0, 0, 1] and an invertible upper 3x3.

    Returns:
        (vertices (V, 3), normals (V, 3), faces (F, 3)), float64 and the faces' dtype.
    """
    matrix = np.asarray(matrix, np.float64)
    a, t = matrix[:3, :3], matrix[:3, 3]
    v = np.asarray(vertices, np.float64) @ a.T + t
    n = np.asarray(normals, np.float64) @ np.linalg.inv(a)  # rows: (A^-T n)^T = n^T A^-1
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    faces = np.asarray(faces)
    if np.linalg.det(a) < 0:
        faces = faces[:, [1, 0, 2]]
    return v, n, faces
