"""The model matrix of a scene file's `transform` (translate, rotate, scale), in NumPy
only: scene files are checked with it before JAX is loaded."""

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
