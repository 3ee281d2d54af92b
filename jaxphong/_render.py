"""`render`: rasterise, then shade. Nothing else."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._arrays import is_traced
from ._buckets import bucket_size, pad_scene
from ._jit import compiled_when_eager
from ._kept import kept_call
from ._raster import Fragments, Visibility, barycentrics, packed_indices, rasterize, visibility
from ._scene import Scene
from ._shading import Surface, shade_surface, shade_surface_both, surface


def rasterize_scene(scene: Scene) -> Fragments:
    """`rasterize` with the scene's mesh, camera and image size."""
    return rasterize(scene.mesh, scene.camera, scene.width, scene.height)


def scene_surface(scene: Scene, fragments: Fragments | None = None) -> Surface:
    """The scene's `Surface` (rasterising first unless `fragments` is given)."""
    if fragments is None:
        fragments = rasterize_scene(scene)
    return _surface(fragments, scene.mesh, scene.camera, scene.shading)


def _shading_inputs(scene: Scene) -> dict:
    """What `shade_surface` reads of a scene (not its mesh, file names or other static
    fields: called eagerly, those would key a compiled program of their own)."""
    return dict(lights=scene.lights, material=scene.material, light_model=scene.light_model,
                back_material=scene.back_material, specular_model=scene.specular_model,
                background=scene.background, terms=scene.terms)


def shade_scene(scene: Scene, surf: Surface, *, clamp: bool = True,
                spot_edge_deg: float = 0.0) -> Float[Array, "H W 4"]:
    """Shade a precomputed `Surface` with the scene's lights, materials and light model."""
    return _shade(surf, clamp=clamp, spot_edge_deg=spot_edge_deg, **_shading_inputs(scene))


def shade_scene_both(scene: Scene, surf: Surface, *, spot_edge_deg: float = 0.0):
    """(clamped, unclamped) images of `shade_scene`, from one lighting evaluation."""
    return _shade_both(surf, spot_edge_deg=spot_edge_deg, **_shading_inputs(scene))


# Called eagerly (outside jit, grad, vmap), each runs as one compiled program per input
# shapes and settings, rather than each of its operations compiled and dispatched alone.
_surface = compiled_when_eager(surface)
_shade = compiled_when_eager(shade_surface)
_shade_both = compiled_when_eager(shade_surface_both)


# Shading runs on the covered pixels only, packed into a buffer of a quarter of the image
# when they fit (a mesh framed in view covers ~15-25% of it), else into the whole image.
# Each size is a branch of a `lax.switch`, compiled: more sizes would fit better and
# compile longer (~0.8 s a size for the forward pass, ~1.6 s for its gradient, suzanne).
# Below 128x128 the quarter buffer saves microseconds and costs that compilation, so small
# images get the whole-image buffer alone (no switch).
_SHADED_FRACTIONS = (4, 1)
_PACK_MIN_PIXELS = 128 * 128


@functools.cache
def _packed_shading(size: int, clamp: bool, spot_edge_deg: float):
    """The `lax.switch` branch that shades the first `size` of the packed pixels.

    Built once per (size, clamp, spot_edge_deg), so that the branch is the same function
    at every call: JAX then reuses its trace and compilation when `render` runs eagerly.
    """
    def branch(scene, vis, order, n_covered):
        n_pix = order.shape[0]
        pixels = order[:size]  # OpenGL row order
        picked = _picked(vis, scene.mesh.faces, pixels, scene.width, scene.height)
        colour = shade_scene(scene, scene_surface(scene, picked), clamp=clamp,
                             spot_edge_deg=spot_edge_deg)[:, 0]
        # To image order (row 0 at the top); past the covered pixels, nothing.
        row, col = pixels // scene.width, pixels % scene.width
        target = jnp.where(jnp.arange(size) < n_covered, (scene.height - 1 - row) * scene.width + col, n_pix)
        empty = jnp.broadcast_to(jnp.asarray(scene.background, colour.dtype), (n_pix, 4))
        return empty.at[target].set(colour, mode="drop", unique_indices=True)
    return branch


def _picked(vis: Visibility, faces, pixels, width: int, height: int) -> Fragments:
    """`Fragments` at some pixels (flat OpenGL-order indices), as an (N, 1) image."""
    column = lambda x: x[pixels][:, None]
    return Fragments(
        triangle=column(vis.face),
        barycentric=barycentrics(vis, faces, pixels, width, height)[:, None],
        depth=column(vis.depth), front_facing=column(vis.front_facing), coverage=column(vis.coverage))


def _visibility_parts(mesh, camera, width: int, height: int):
    vis = visibility(mesh, camera, width, height)
    order, n_covered = packed_indices(vis.coverage)
    return (*vis, order, n_covered)


def visibility_stage(mesh, camera, width: int, height: int):
    """The first stage of a render: which face is seen at each pixel, and the covered
    pixels packed first. It is the discrete part of a render (nothing in it has a
    derivative but the vertices' clip coordinates), compiled on its own, so that renders
    and fits of one mesh size and image size share it whatever their lights, materials
    and shading; a fit runs it once and then shades only what it found.

    Args:
        mesh: the `Mesh` (placed in the world).
        camera: the `Camera`.
        width, height: the image size in pixels.

    Returns:
        (vis, order, n_covered): the `Visibility` of the P = width x height pixels, in
        OpenGL's row order (row 0 at the bottom); order (P,) int32, the indices of the
        covered pixels first, in that order, then zeros; n_covered () int32, how many.
    """
    out = kept_call("visibility", _visibility_parts, mesh, camera, int(width), int(height))
    return Visibility(*out[:5]), out[5], out[6]


def _shade_parts(scene, vis, order, n_covered, size: int, clamp: bool, spot_edge_deg: float):
    image = _packed_shading(size, clamp, spot_edge_deg)(scene, vis, order, n_covered)
    return (image.reshape(scene.height, scene.width, 4),)


def _surface_parts(mesh, camera, vis, pixels, width: int, height: int, shading: str):
    surf = surface(_picked(vis, mesh.faces, pixels, width, height), mesh, camera, shading)
    optional = (surf.material_index, surf.texcoords, surf.colors)  # each there or not, as the mesh says
    return (surf.points, surf.normals, surf.pixel_vertices, surf.pixel_weights, surf.front_facing,
            surf.coverage, surf.view) + tuple(x for x in optional if x is not None)


def surface_at(mesh, camera, vis: Visibility, pixels, width: int, height: int, shading: str) -> Surface:
    """The second stage, at some pixels only: the eye-space points, normals and (in
    gouraud shading) vertices of the `Surface` there, from `visibility_stage`'s result:
    what a fit shades at every step, without the rest of the image.

    Args:
        mesh, camera, width, height: as given to `visibility_stage`.
        vis: its `Visibility`.
        pixels: (N,) int32 flat pixel indices in OpenGL's row order (its `order[:n]`).
        shading: "flat", "gouraud" or "phong".

    Returns:
        The `Surface` of those N pixels, as an (N, 1) image.
    """
    out = kept_call("surface", _surface_parts, mesh, camera, vis, pixels, int(width), int(height), str(shading))
    rest = iter(out[7:])
    has = (mesh.face_material, mesh.texcoords, mesh.vertex_colors)
    return Surface(*out[:7], shading, *(None if x is None else next(rest) for x in has))


def render(scene: Scene, *, clamp: bool = True, spot_edge_deg: float = 0.0) -> Float[Array, "H W 4"]:
    """Render `scene` to an (H, W, 4) RGBA float image, row 0 at the top.

    Pure and jit-able (`jp.jit(render)`, `jax.jit(render)` or `eqx.filter_jit(render)`);
    differentiable with respect to every array in the scene (visibility is held fixed).
    See `shade_surface` for `clamp` and `spot_edge_deg`.

    Called outside a transformation (no `jit`, `grad`, `vmap`), it runs as two compiled
    programs that JAX keeps: visibility (per image size and mesh size bucket, see
    `pad_mesh`), then the lighting of the covered pixels in a buffer of `bucket_size` of
    their count. Eager calls are then as fast as jitted ones, and a new mesh, camera or
    light of similar size compiles nothing new. Under `jax.jit` it is one program, as
    below.

    The image equals `shade_scene(scene, scene_surface(scene))`, but only covered pixels
    get barycentrics and are lit (in "gouraud" shading, interpolated): where they are at
    most a quarter of an image of 128x128 or more, they are packed into a buffer that size
    (phong, suzanne: 3.1 -> 2.1 ms at 128x128, 160 -> 66 ms at 1024x1024). It is a
    `lax.switch`; under `jax.vmap` both branches run.
    """
    if not is_traced(scene):
        padded = pad_scene(scene).replace(mesh_path=None)  # (a static field: it would key the program)
        vis, order, n_covered = visibility_stage(padded.mesh, padded.camera, scene.width, scene.height)
        size = min(bucket_size(int(n_covered)), scene.width * scene.height)
        return kept_call("shade", _shade_parts, padded, vis, order, n_covered, size, bool(clamp),
                         float(spot_edge_deg))[0]
    vis = visibility(scene.mesh, scene.camera, scene.width, scene.height)
    n_pix = vis.coverage.shape[0]
    # The covered pixels' flat indices first, in order; only they get barycentrics.
    order, n_covered = packed_indices(vis.coverage)
    fractions = _SHADED_FRACTIONS if n_pix >= _PACK_MIN_PIXELS else (1,)
    sizes = sorted({-(-n_pix // d) for d in fractions})
    which = jnp.sum(jnp.asarray(sizes[:-1]) < n_covered, dtype=jnp.int32)
    branches = [_packed_shading(size, bool(clamp), float(spot_edge_deg)) for size in sizes]
    image = jax.lax.switch(which, branches, scene, vis, order, n_covered)
    return image.reshape(scene.height, scene.width, 4)
