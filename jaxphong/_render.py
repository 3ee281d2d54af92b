"""`render`: rasterise, then shade. Nothing else."""

from __future__ import annotations

from jaxtyping import Array, Float

from ._raster import Fragments, rasterize
from ._scene import Scene
from ._shading import Surface, shade_surface, shade_surface_both, surface


def rasterize_scene(scene: Scene) -> Fragments:
    """`rasterize` with the scene's mesh, camera and image size."""
    return rasterize(scene.mesh, scene.camera, scene.width, scene.height)


def scene_surface(scene: Scene, fragments: Fragments | None = None) -> Surface:
    """The scene's `Surface` (rasterising first unless `fragments` is given)."""
    if fragments is None:
        fragments = rasterize_scene(scene)
    return surface(fragments, scene.mesh, scene.camera, scene.shading)


def shade_scene(scene: Scene, surf: Surface, *, clamp: bool = True,
                spot_edge_deg: float = 0.0) -> Float[Array, "H W 4"]:
    """Shade a precomputed `Surface` with the scene's lights, materials and light model."""
    return shade_surface(surf, scene.lights, scene.material, scene.light_model,
                         back_material=scene.back_material,
                         specular_model=scene.specular_model, background=scene.background,
                         clamp=clamp, spot_edge_deg=spot_edge_deg, terms=scene.terms)


def shade_scene_both(scene: Scene, surf: Surface, *, spot_edge_deg: float = 0.0):
    """(clamped, unclamped) images of `shade_scene`, from one lighting evaluation."""
    return shade_surface_both(surf, scene.lights, scene.material, scene.light_model,
                              back_material=scene.back_material, specular_model=scene.specular_model,
                              background=scene.background, spot_edge_deg=spot_edge_deg, terms=scene.terms)


def render(scene: Scene, *, clamp: bool = True, spot_edge_deg: float = 0.0) -> Float[Array, "H W 4"]:
    """Render `scene` to an (H, W, 4) RGBA float image, row 0 at the top.

    Pure and jit-able (`jax.jit(render)` or `eqx.filter_jit(render)`); differentiable
    with respect to every array in the scene (visibility is held fixed). See
    `shade_surface` for `clamp` and `spot_edge_deg`.
    """
    return shade_scene(scene, scene_surface(scene), clamp=clamp, spot_edge_deg=spot_edge_deg)
