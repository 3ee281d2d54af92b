"""The camera: gluLookAt and gluPerspective, as matrices."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, finite, in_range, is_traced
from ._math import normalize


from ._limits import MAX_FOVY_DEG as MAX_FOVY_DEG  # the widest field of view, and why


class Camera(eqx.Module):
    """A pinhole camera, as gluLookAt(eye, target, up) and gluPerspective(fovy, aspect, near, far).

    Fields:
        eye: (3,) world-space position of the camera.
        target: (3,) world-space point the camera looks at.
        up: (3,) world-space up direction (need not be unit or orthogonal to the view).
        fovy_deg: () vertical field of view, degrees.
        near, far: () distances to the clipping planes, world units, 0 < near < far.

    The aspect ratio is not stored: it is width / height of the image being rendered.
    ValueError for a value that is not finite, a field of view outside (0, MAX_FOVY_DEG], a
    near plane <= 0 or >= far, or a target at the eye (not looked at inside `jit`).
    """

    eye: Float[Array, "3"]
    target: Float[Array, "3"]
    up: Float[Array, "3"]
    fovy_deg: Float[Array, ""]
    near: Float[Array, ""]
    far: Float[Array, ""]

    def __init__(self, eye=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                 fovy_deg=45.0, near=0.1, far=100.0):
        self.eye = as_float(finite(eye, "Camera.eye"))
        self.target = as_float(finite(target, "Camera.target"))
        self.up = as_float(finite(up, "Camera.up"))
        self.fovy_deg = as_float(finite(fovy_deg, "Camera.fovy_deg"))
        self.near = as_float(finite(near, "Camera.near"))
        self.far = as_float(finite(far, "Camera.far"))
        for name in ("eye", "target", "up"):
            if getattr(self, name).shape != (3,):
                raise ValueError(f"Camera.{name} must have shape (3,), got {getattr(self, name).shape}")
        # gluPerspective's: a field of view in (0, 180) degrees (up to MAX_FOVY_DEG in
        # float32), 0 < near < far.
        in_range(self.fovy_deg, "Camera.fovy_deg", 0, MAX_FOVY_DEG, above=True,
                 what="gluPerspective's range, as float32's tan(fovy / 2) holds it")
        in_range(self.near, "Camera.near", 0, above=True, what="gluPerspective's range")
        if not is_traced((self.near, self.far)) and not float(self.far) > float(self.near):
            raise ValueError(f"Camera.far ({float(self.far):g}) must be greater than Camera.near ({float(self.near):g})")
        if not is_traced((self.eye, self.target)) and np.array_equal(np.asarray(self.eye), np.asarray(self.target)):
            raise ValueError("Camera.target equals Camera.eye: the view direction is undefined")

    def view_matrix(self) -> Float[Array, "4 4"]:
        """World -> eye coordinates (gluLookAt): the camera at the origin looking down -z."""
        # `normalize`, not `safe_normalize`: any nonzero view direction and up vector,
        # however short (an up of 1e-20 is an up, for OpenGL), gives a camera.
        f = normalize(self.target - self.eye)
        s = normalize(jnp.cross(f, self.up))
        u = jnp.cross(s, f)
        rot = jnp.stack([s, u, -f])
        return jnp.concatenate(
            [jnp.concatenate([rot, -(rot @ self.eye)[:, None]], axis=1),
             jnp.array([[0.0, 0.0, 0.0, 1.0]], dtype=rot.dtype)], axis=0)

    def projection_matrix(self, aspect: float) -> Float[Array, "4 4"]:
        """Eye -> clip coordinates (gluPerspective) for the given aspect = width / height."""
        f = 1.0 / jnp.tan(jnp.deg2rad(self.fovy_deg) / 2)
        n, fa = self.near, self.far
        zero = jnp.zeros_like(f)
        return jnp.stack([
            jnp.stack([f / aspect, zero, zero, zero]),
            jnp.stack([zero, f, zero, zero]),
            jnp.stack([zero, zero, (fa + n) / (n - fa), 2 * fa * n / (n - fa)]),
            jnp.stack([zero, zero, -jnp.ones_like(f), zero]),
        ])
