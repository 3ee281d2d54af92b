"""Lights, the light model and materials: the glLight / glLightModel / glMaterial state."""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, broadcast, finite, in_range, is_traced, rgba as _rgba
from ._math import normalize

from ._limits import MAX_SHININESS as MAX_SHININESS  # OpenGL's largest shininess and spot exponent


class Light(eqx.Module):
    """One or more OpenGL lights (glLight), stacked along a leading axis of length L.

    All vectors are given in **world** coordinates; rendering moves them to eye space with
    the camera's view matrix, as OpenGL does for a light set while the modelview holds
    the view.

    Fields (L = number of lights):
        ambient, diffuse, specular: (L, 4) RGBA.
        position: (L, 4) homogeneous; w = 0 makes a directional light whose xyz points
            *towards* the light.
        spot_direction: (L, 3) axis of the spot cone (need not be unit).
        spot_exponent: (L,) concentration within the cone, >= 0.
        spot_cutoff: (L,) half-angle of the cone in degrees: [0, 90], or 180 for no spot.
        constant_attenuation, linear_attenuation, quadratic_attenuation: (L,) k0, k1, k2
            >= 0, with attenuation 1 / (k0 + k1 d + k2 d^2) at distance d (world units);
            ignored for directional lights.

    Raises ValueError, naming the field, for a value OpenGL refuses (a spot exponent
    outside [0, 128], a cutoff outside [0, 90] and not 180, a negative attenuation, a
    positional light whose three attenuations are all zero) or that is not finite
    (values are checked when they are concrete, not inside `jit`).
    """

    ambient: Float[Array, "L 4"]
    diffuse: Float[Array, "L 4"]
    specular: Float[Array, "L 4"]
    position: Float[Array, "L 4"]
    spot_direction: Float[Array, "L 3"]
    spot_exponent: Float[Array, " L"]
    spot_cutoff: Float[Array, " L"]
    constant_attenuation: Float[Array, " L"]
    linear_attenuation: Float[Array, " L"]
    quadratic_attenuation: Float[Array, " L"]

    def __init__(self, ambient=(0, 0, 0, 1), diffuse=(1, 1, 1, 1), specular=(1, 1, 1, 1),
                 position=(0, 0, 1, 0), spot_direction=(0, 0, -1), spot_exponent=0.0,
                 spot_cutoff=180.0, constant_attenuation=1.0, linear_attenuation=0.0,
                 quadratic_attenuation=0.0):
        # The number of lights L comes from `position`; every other field broadcasts to it,
        # so `Light(position=[[...], [...]])` gives two default-coloured lights.
        position = as_float(finite(position, "Light.position"))
        if position.ndim not in (1, 2) or position.shape[-1] != 4:
            raise ValueError(f"Light.position must have shape (4,) or (L, 4), got {position.shape}")
        if position.ndim == 1:
            position = position[None]
        n_lights = position.shape[0]

        def vec(x, name, n):
            x = as_float(finite(x, f"Light.{name}"))
            if n == 4:
                x = _rgba(x, f"Light.{name}")
            if x.shape[-1:] != (n,) or x.ndim > 2:
                raise ValueError(f"Light.{name} must have shape ({n},) or (L, {n}), got {x.shape}")
            return broadcast(x, (n_lights, n))

        def scalar(x, name):
            x = as_float(finite(x, f"Light.{name}"))
            if x.ndim > 1 or (x.ndim == 1 and x.shape[0] not in (1, n_lights)):
                raise ValueError(f"Light.{name} must be a number or have shape (L,), got {x.shape}")
            return broadcast(x, (n_lights,))

        self.position = position
        self.ambient = vec(ambient, "ambient", 4)
        self.diffuse = vec(diffuse, "diffuse", 4)
        self.specular = vec(specular, "specular", 4)
        self.spot_direction = vec(spot_direction, "spot_direction", 3)
        self.spot_exponent = scalar(spot_exponent, "spot_exponent")
        self.spot_cutoff = scalar(spot_cutoff, "spot_cutoff")
        self.constant_attenuation = scalar(constant_attenuation, "constant_attenuation")
        self.linear_attenuation = scalar(linear_attenuation, "linear_attenuation")
        self.quadratic_attenuation = scalar(quadratic_attenuation, "quadratic_attenuation")
        _check_gl_ranges(self)

    @property
    def count(self) -> int:
        return self.position.shape[0]

    def to_eye(self, view: Float[Array, "4 4"]) -> "Light":
        """These lights with position and spot direction moved into eye coordinates, and
        the directions (spot direction; a directional light's xyz) made unit vectors.

        OpenGL uses only their direction and normalises any nonzero vector, however short
        or long: `normalize` does too (a direction of 1e-20 in every component lights the
        scene; a zero one stays zero). Done here, once per light, rather than per point,
        and before the rotation to eye space (a rotation keeps them unit): XLA fuses
        elementwise work on these (L, 4) arrays into every per-pixel loop that reads
        them, where the matrix product's result is read as it is (normalising after it
        cost 8% of a phong gradient).
        """
        directional = self.position[:, 3:] == 0
        position = jnp.where(directional, jnp.concatenate([normalize(self.position[:, :3]), self.position[:, 3:]],
                                                          axis=1), self.position)
        position = position @ view.T
        spot_direction = normalize(self.spot_direction) @ view[:3, :3].T
        return eqx.tree_at(lambda l: (l.position, l.spot_direction), self,
                           (position, spot_direction))

    @staticmethod
    def stack(lights: "list[Light]") -> "Light":
        """Concatenate several `Light`s along the light axis."""
        import jax
        return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *lights)


def _check_gl_ranges(light: "Light") -> None:
    """OpenGL's ranges for a glLight state (as scene files are read): ValueError naming
    the field. Values being traced are not looked at."""
    gl = "OpenGL's range"
    in_range(light.spot_exponent, "Light.spot_exponent", 0, MAX_SHININESS, what=gl)
    in_range(light.spot_cutoff, "Light.spot_cutoff", 0, 90, also=(180,), what=gl)
    for name in ("constant_attenuation", "linear_attenuation", "quadratic_attenuation"):
        in_range(getattr(light, name), f"Light.{name}", 0, what=gl)
    parts = (light.position, light.constant_attenuation, light.linear_attenuation, light.quadratic_attenuation)
    if not is_traced(parts):
        w, c, lin, q = (np.asarray(x) for x in parts)
        none = (w[:, 3] != 0) & (c == 0) & (lin == 0) & (q == 0)
        if none.any():
            raise ValueError(f"Light {int(np.flatnonzero(none)[0])}: a positional light's constant, linear and "
                             "quadratic attenuation are all zero (its light would be divided by zero)")


class LightModel(eqx.Module):
    """glLightModel state.

    Fields:
        ambient: (4,) global ambient RGBA, a_cs.
        local_viewer: static bool; True uses the true direction to the eye in the
            specular term, False the direction (0, 0, 1) (an infinitely distant viewer).
        two_side: static bool; True lights back-facing polygons with the back material
            and the reversed normal.
    """

    ambient: Float[Array, "4"]
    local_viewer: bool = eqx.field(static=True)
    two_side: bool = eqx.field(static=True)

    def __init__(self, ambient=(0.2, 0.2, 0.2, 1.0), local_viewer=False, two_side=False):
        self.ambient = _rgba(finite(ambient, "LightModel.ambient"), "LightModel.ambient")
        self.local_viewer = bool(local_viewer)
        self.two_side = bool(two_side)


if TYPE_CHECKING:
    from ._texture import Texture


class Material(eqx.Module):
    """One glMaterial face state.

    Fields:
        ambient, diffuse, specular, emission: (4,) RGBA; the result's alpha is diffuse's.
        shininess: () specular exponent, OpenGL accepts [0, 128] (ValueError outside
            it, or for a value that is not finite; not looked at inside `jit`).
        diffuse_map: the material's texture (an MTL's `map_Kd`), a `Texture`, or None
            (no texturing: the image is today's, bit for bit). For a stacked material
            (M materials) a tuple of M entries, each a `Texture` or None. Drawn with
            GL_MODULATE and GL_SEPARATE_SPECULAR_COLOR: see docs/textures.md. On a
            two-sided mesh back faces are textured by the front material's map (OpenGL
            has one texture state for both sides); `back_material.diffuse_map` is unused,
            and so is every map on a mesh without `texcoords`.
    """

    ambient: Float[Array, "4"]
    diffuse: Float[Array, "4"]
    specular: Float[Array, "4"]
    emission: Float[Array, "4"]
    shininess: Float[Array, ""]
    diffuse_map: "Texture | tuple[Texture | None, ...] | None" = None

    def __init__(self, ambient=(0.2, 0.2, 0.2, 1.0), diffuse=(0.8, 0.8, 0.8, 1.0),
                 specular=(0.0, 0.0, 0.0, 1.0), emission=(0.0, 0.0, 0.0, 1.0), shininess=0.0,
                 diffuse_map=None):
        self.ambient = _rgba(finite(ambient, "Material.ambient"), "Material.ambient")
        self.diffuse = _rgba(finite(diffuse, "Material.diffuse"), "Material.diffuse")
        self.specular = _rgba(finite(specular, "Material.specular"), "Material.specular")
        self.emission = _rgba(finite(emission, "Material.emission"), "Material.emission")
        self.shininess = as_float(finite(shininess, "Material.shininess"))
        in_range(self.shininess, "Material.shininess", 0, MAX_SHININESS, what="OpenGL's range")
        from ._texture import Texture
        maps = diffuse_map if isinstance(diffuse_map, tuple) else (diffuse_map,)
        if not all(m is None or isinstance(m, Texture) for m in maps):
            raise ValueError("Material.diffuse_map must be a Texture, None, or (stacked materials) a tuple of those")
        if isinstance(diffuse_map, tuple):
            m = self.shininess.shape[0] if self.shininess.ndim == 1 else None
            if m != len(diffuse_map):
                raise ValueError(f"Material.diffuse_map: a tuple of {len(diffuse_map)} maps needs a stack of as "
                                 f"many materials, got shininess of shape {self.shininess.shape}")
            if all(t is None for t in diffuse_map):
                diffuse_map = None
        self.diffuse_map = diffuse_map
