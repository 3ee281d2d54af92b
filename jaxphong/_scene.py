"""Scenes: everything one image needs (the `Scene` pytree), the limits on its values, and
OpenGL's defaults. The JSON scene-file format is `jaxphong._scene_file`."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from ._arrays import is_traced, strong_types
from ._camera import Camera
from ._errors import SceneError as SceneError, SceneWarning as SceneWarning
from ._lighting import SPECULAR_MODELS, Terms, needed_terms
from ._lights import Light, LightModel, Material
# What a scene may hold and OpenGL's defaults (in `jaxphong._limits`: read before JAX loads, too).
from ._limits import (  # noqa: F401
    COORDINATE_LIMIT, COLOUR_LIMIT, MIN_NEAR_FAR_RATIO, NEAR_LIMITS,
    FOVY_LIMITS, UP_MIN_SINE, MIN_TRANSFORM_RATIO, _MAX_JSON_DEPTH,
    LIGHT_DEFAULTS, MATERIAL_DEFAULTS, CAMERA_DEFAULTS, LIGHT_MODEL_DEFAULTS, IMAGE_DEFAULTS,
)
from ._mesh import Mesh
from ._scene_origin import MeshOrigin as MeshOrigin, SceneObject as SceneObject  # (no JAX)
from ._raster import MAX_IMAGE_SIDE
from ._shading import SHADINGS


def check_image_size(width, height) -> None:
    """SceneError unless width and height are integers in [1, MAX_IMAGE_SIDE]."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneError(f"image {name} must be an integer, got {v!r}")
        if not 1 <= v <= MAX_IMAGE_SIDE:
            raise SceneError(f"image {name} {v} is out of range [1, {MAX_IMAGE_SIDE}] "
                             f"(image size {width}x{height})")


class Scene(eqx.Module):
    """One image's worth of state.

    Fields:
        mesh, camera, lights, light_model: see their classes.
        material: front material (also the back one unless `back_material` is set).
        back_material: back material for two-sided lighting, or None; stacked as
            `material` is in a scene of several materials.
        background: (4,) RGBA where nothing is drawn.
        width, height: static image size in pixels, each in [1, MAX_IMAGE_SIDE] (16384).
        shading: static "flat" | "gouraud" | "phong".
        specular_model: static "blinn" | "phong".
        mesh_path: static path the mesh came from (for saving), or None.
        material_names: static, for a mesh of several materials (`Mesh.face_material`):
            their names, in the order of the stacked `material` fields ((M, 4) colours,
            (M,) shininess); None for one material.
        terms: static `Terms`, the parts of the lighting equation the renderer compiles;
            the default is all of them. `simplify` sets them from the scene's values.
        origin: static `MeshOrigin` (the objects of a scene file's `meshes`, the .mtl's
            illumination models), or None for a scene built in code.

    A bad static field (an image too large, an unknown shading) raises SceneError, also
    from `replace`. Weakly typed arrays (`jnp.asarray(10.0)`) are stored as ordinary
    ones of their dtype, so that they key no compiled program of their own.
    """

    # (Converted at construction and at `replace`: see `strong_types`.)
    mesh: Mesh = eqx.field(converter=strong_types)
    camera: Camera = eqx.field(converter=strong_types)
    lights: Light = eqx.field(converter=strong_types)
    light_model: LightModel = eqx.field(converter=strong_types)
    material: Material = eqx.field(converter=strong_types)
    back_material: Material | None = eqx.field(converter=strong_types)
    background: Float[Array, "4"] = eqx.field(converter=strong_types)
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    shading: str = eqx.field(static=True, default="gouraud")
    specular_model: str = eqx.field(static=True, default="blinn")
    mesh_path: str | None = eqx.field(static=True, default=None)
    terms: Terms = eqx.field(static=True, default=Terms())
    material_names: tuple | None = eqx.field(static=True, default=None)
    origin: MeshOrigin | None = eqx.field(static=True, default=None)

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed (static ones too, unlike `eqx.tree_at`).

        `mesh_path=None` also drops `origin` (unless it is given): both say where the mesh
        came from, and what renders and fits compile must not depend on either."""
        import dataclasses
        if "mesh_path" in changes and changes["mesh_path"] is None:
            changes.setdefault("origin", None)
        return dataclasses.replace(self, **changes)

    def __check_init__(self):
        check_image_size(self.width, self.height)
        if self.shading not in SHADINGS:
            raise SceneError(f"shading must be one of {SHADINGS}, got {self.shading!r}")
        if self.specular_model not in SPECULAR_MODELS:
            raise SceneError(f"specular_model must be one of {SPECULAR_MODELS}, got {self.specular_model!r}")
        stacked = getattr(self.material.shininess, "ndim", 0) == 1
        if self.material_names is not None:
            m = len(self.material_names)
            if not stacked or self.material.shininess.shape[0] != m:
                raise SceneError(f"material_names names {m} materials, but material holds "
                                 f"{getattr(self.material.shininess, 'shape', ())} shininess values")
        elif stacked:
            raise SceneError("a stacked material (several materials) needs material_names")
        faces_material = None if self.mesh is None else self.mesh.face_material
        if faces_material is not None:
            if self.material_names is None:
                raise SceneError("mesh.face_material picks one of several materials per face, but the scene "
                                 "has one material: give material_names and stacked materials, or no face_material")
            if not is_traced(faces_material) and faces_material.size:
                m, top = len(self.material_names), int(np.max(np.asarray(faces_material)))
                if top >= m:
                    raise SceneError(f"mesh.face_material names material {top}, but the scene has {m} "
                                     f"materials (material_names)")
        back = self.back_material
        if back is not None and getattr(back.shininess, "shape", ()) != getattr(self.material.shininess, "shape", ()):
            raise SceneError(f"back_material holds {getattr(back.shininess, 'shape', ())} shininess values, "
                             f"material {getattr(self.material.shininess, 'shape', ())}: one back per front")




def simplify(scene: Scene, keep: Terms = Terms.none()) -> Scene:
    """`scene` with `terms` cut down to the parts of the lighting equation its values use,
    plus those in `keep` (for instance the terms a fit's free parameters may switch on).

    Renders the same image (to rounding) with less work: no spot cone when no light has
    one, no distance or attenuation for directional lights or k = (1, 0, 0), no specular
    term when no material's specular colour meets a light's. Call it on concrete values,
    outside `jax.jit`.
    """
    materials = [scene.material] + ([scene.back_material] if scene.back_material is not None else [])
    return scene.replace(terms=needed_terms(scene.lights, materials).union(keep))
