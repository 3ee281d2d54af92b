"""A target of a fit: the pixels of one image that count, the surface they show, and the
residual of a shading against them.

Visibility is computed once per target (`jaxphong.scene_surface`); each solver step
only re-shades. The residual is the colour difference over the pixels the mesh covers in
both render and target (the clamped colour, as OpenGL draws it: per vertex before
interpolation in gouraud shading), with saturated target channels treated as censored: a
target at 1 only penalises a prediction below 1 (and one at 0 a prediction above 0),
computed from the unclamped colour so that its gradient survives.
"""

from __future__ import annotations

import hashlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from . import _slots
from ._checks import FitError
from ._pixels import TARGET_RANGE_SLACK as TARGET_RANGE_SLACK  # (NumPy only: checked before JAX loads)
from ._pixels import check_target as check_target


class Target(eqx.Module):
    """One image to fit, reduced to the pixels that count, in one slot per pixel of the
    image (`fitting._slots`: the shapes are the image size's, whatever the object covers).

    Fields:
        scene: the target's shading state (lights, materials, light model, background,
            lighting terms). Its geometry is all in `surface`, so the mesh is dropped and
            the image size set to 1x1: targets of other meshes, cameras and objects of
            one image size then share every compiled solver step.
        surface: the `Surface` at the N slots, as an (N, 1) image; in gouraud shading with
            only the vertices the fitted pixels use (their count padded to a rung of
            `fitting._slots.VERTEX_RUNGS`).
        colour: (N, 1, 3) target colours; weight: (N, 1) weights, 0 on the padding;
        pixels: (N,) flat pixel indices (row * W + column, row 0 at the top).
        count: () int, how many of the N are real pixels (the rest repeat one of them with
            weight 0: their residual and its derivatives are exactly 0).
    N is the image's pixel count (without buckets, `count`).
    """

    scene: jp.Scene
    surface: jp.Surface
    colour: jax.Array
    weight: jax.Array
    pixels: jax.Array
    count: jax.Array


def make_target(scene: jp.Scene, image, mask=None, weight=None, *, buckets: bool = True) -> Target:
    """Prepare one target: rasterise once, and decide which pixels count.

    Args:
        scene: the scene the target was taken with (initial guess for the free values).
        image: (H, W, 3) or (H, W, 4) linear colours in [0, 1]; with 4 channels, alpha 0
            marks pixels where the target shows no mesh.
        mask: optional (H, W) bool, pixels to use.
        weight: optional (H, W) float >= 0, per-pixel weights.
        buckets: pad the mesh to `jaxphong.bucket_size`, the fitted pixels to one slot
            per pixel of the image and (gouraud) the vertices they use to a rung of
            `fitting._slots.VERTEX_RUNGS`, so that fits of other objects, cameras and
            materials at one image size share compiled code; False uses the exact sizes
            (each new size compiles anew).

    Raises:
        FitError: on a size mismatch, non-finite values, or an empty set of pixels.

    Rasterising is compiled once per image size and mesh size (bucket), and shared with
    `jaxphong.render`; the pixels are selected on the host, so that another pixel count
    compiles nothing.
    """
    return _make_target(scene, image, mask, weight, buckets, None)


def _make_target(scene: jp.Scene, image, mask, weight, buckets: bool, shared: dict | None,
                 exact_pixels: bool = False) -> Target:
    """`make_target`; `shared`, a dict kept by the caller over several targets, holds the
    visibility of each mesh, camera and image size and the surface at each set of pixels
    already prepared (keyed by their values: `_geometry_key`), so that targets of one
    scene rasterise and gather once."""
    dtype = np.dtype(scene.mesh.vertices.dtype)
    image = check_target(image).astype(dtype)
    if image.shape[:2] != (scene.height, scene.width):
        raise FitError(f"target is {image.shape[1]}x{image.shape[0]} but the scene renders "
                       f"{scene.width}x{scene.height}")
    # `exact_pixels` (a fit of texture maps, whose Jacobian products cost a gather and a
    # scatter per slot): the fitted pixels alone, on the padded geometry all fits share.
    padded = buckets or exact_pixels
    view_key = _geometry_key(scene, padded)
    geometry, vis, coverage = _shared(shared, lambda: view_key, lambda: _visibility(scene, padded, view_key))
    w = coverage.astype(dtype)
    if image.shape[2] == 4:
        w = w * (image[..., 3] > 0)
    for name, extra in (("mask", mask), ("weight", weight)):
        if extra is None:
            continue
        extra = np.asarray(extra, dtype)
        if extra.shape != image.shape[:2]:
            raise FitError(f"{name} is {extra.shape[1]}x{extra.shape[0]}, target is "
                           f"{image.shape[1]}x{image.shape[0]}")
        w = w * (extra > 0 if name == "mask" else np.maximum(extra, 0))
    # Only covered pixels with weight enter the residual: shading the rest would cost
    # time and tell nothing.
    real = np.flatnonzero(w.reshape(-1) > 0).astype(np.int32)
    if real.size == 0:
        raise FitError("no pixel to fit: the mesh, the target's alpha and the mask do not overlap")
    slotted = buckets and not exact_pixels  # a slot per image pixel (else the fitted pixels alone)
    pixels = _slots.slots(real, scene.width, scene.height, slotted)
    n = pixels.size
    pixel_weight = np.where(np.arange(n) < real.size, w.reshape(-1)[pixels], 0).astype(dtype)
    pad_to = scene.width * scene.height if exact_pixels else None
    surface_key = (view_key, scene.shading, exact_pixels, pixels.tobytes())
    surface = _shared(shared, lambda: surface_key,
                      lambda: _last("surface", surface_key, lambda: _surface(scene, geometry, vis, pixels, n,
                                                                             slotted, pad_to)))
    shading_state = scene.replace(mesh=None, width=1, height=1, mesh_path=None)
    colour = image[..., :3].reshape(-1, 3)[pixels][:, None]
    return Target(shading_state, surface, *jax.device_put([colour, pixel_weight[:, None], pixels,
                                                           np.int32(real.size)]))


def _shared(shared: dict | None, key, compute):
    """`compute()`, or with a `shared` dict the value it holds under `key()` (computed
    and kept there the first time)."""
    if shared is None:
        return compute()
    k = key()
    if k not in shared:
        shared[k] = compute()
    return shared[k]


def _surface(scene: jp.Scene, geometry: jp.Scene, vis, pixels: np.ndarray, n: int, buckets: bool,
             pad_to: int | None = None) -> jp.Surface:
    """The surface a target is shaded on: at `pixels` (n flat indices, top row first),
    and in gouraud shading the vertices they use only. With `pad_to` the surface is
    computed at that many pixels (the first repeated) and cut back to `pixels`: one
    program for every pixel count at an image size."""
    gl_pixels = _gl_pixels(pixels, scene.width, scene.height, pad_to)
    at = jp.surface_at(geometry.mesh, geometry.camera, vis, jax.device_put(gl_pixels),
                    scene.width, scene.height, scene.shading)
    # One transfer for all of the surface's arrays.
    (points, normals, corners, pixel_weights, front_facing, covered, view, index, texcoords, colors) = jax.device_get(
        (at.points, at.normals, at.pixel_vertices, at.pixel_weights, at.front_facing, at.coverage, at.view,
         at.material_index, at.texcoords, at.colors))
    if gl_pixels.size > n:  # the per-pixel arrays cut back to `pixels`
        cut = lambda x: None if x is None else x[:n]
        corners, pixel_weights, front_facing, covered, texcoords = map(
            cut, (corners, pixel_weights, front_facing, covered, texcoords))
        if scene.shading != "gouraud":  # (in gouraud these are the mesh's vertices')
            points, normals, index, colors = map(cut, (points, normals, index, colors))
    if scene.shading == "gouraud":
        # Light only the vertices the fitted pixels use, numbered afresh in their order
        # (np.unique's result, by marking instead of sorting: linear in the pixels).
        seen = np.zeros(points.shape[0], bool)
        seen[corners.reshape(-1)] = True
        used = np.flatnonzero(seen)
        number = np.zeros(points.shape[0], np.int32)
        number[used] = np.arange(used.size, dtype=np.int32)
        corners = number[corners.reshape(-1)].reshape(n, 1, 3)
        keep = np.concatenate([used, np.full(_slots.vertex_capacity(used.size, n, buckets) - used.size, used[0])])
        points, normals = points[keep], normals[keep]
        index = None if index is None else index[keep]
        colors = None if colors is None else colors[keep]
    # The texture coordinates (per pixel) and vertex colours travel with the surface: a
    # textured material's colour is its map's texel times the lighting.
    put = lambda x: None if x is None else jax.device_put(x)
    return jp.Surface(*jax.device_put([points, normals, corners, pixel_weights, front_facing, covered, view]),
                      scene.shading, put(index), put(texcoords), put(colors))


def _gl_pixels(pixels: np.ndarray, width: int, height: int, pad_to: int | None = None) -> np.ndarray:
    """`pixels` (flat indices, top row first) as OpenGL's (bottom row first), int32,
    padded with the first to `pad_to` where that is more."""
    row, col = np.divmod(pixels, width)
    gl_pixels = ((height - 1 - row) * width + col).astype(np.int32)
    if pad_to is not None and pad_to > gl_pixels.size:
        gl_pixels = np.concatenate([gl_pixels, np.full(pad_to - gl_pixels.size, gl_pixels[0], np.int32)])
    return gl_pixels


def pixel_corners(scene: jp.Scene, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index (N, 3) int32, weight (N, 3)): the mesh vertices of the triangle each of
    `pixels` (N flat indices, top row first) shows, and their perspective-correct
    barycentrics (the gouraud surface's corners there, whatever the scene's shading).

    On the padded geometry a target's visibility has (padding adds vertices after the
    mesh's and no pixel shows a padded triangle), at one slot per pixel of the image: one
    program for every target of an image size, and in gouraud shading the very program
    its surface is made with."""
    geometry, vis, _ = _visibility(scene, True)
    n = pixels.size
    gl_pixels = _gl_pixels(pixels, scene.width, scene.height, scene.width * scene.height)
    at = jp.surface_at(geometry.mesh, geometry.camera, vis, jax.device_put(gl_pixels), scene.width, scene.height,
                       "gouraud")
    index, weight = jax.device_get((at.pixel_vertices, at.pixel_weights))
    return np.asarray(index).reshape(-1, 3)[:n], np.asarray(weight).reshape(-1, 3)[:n]


def _geometry_key(scene: jp.Scene, buckets: bool) -> tuple:
    """What a target's visibility and surface depend on, by value: the mesh's and the
    camera's arrays (a digest of their bytes, shapes and types), the image size, and
    whether the mesh is padded."""
    digest = hashlib.sha256(str(jax.tree.structure((scene.mesh, scene.camera))).encode())  # (static fields)
    for x in jax.tree.leaves((scene.mesh, scene.camera)):
        a = np.asarray(x)
        digest.update(f"{a.shape}{a.dtype}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest(), scene.width, scene.height, buckets


_kept: dict = {}  # what -> (key, value): the last visibility and surface made (`_last`)


def _last(what: str, key, compute):
    """`compute()`, or the value it gave for an equal `key` the last time (one kept per
    `what`). Reading a target from a file measures its noise over the covered pixels
    (`fitting._photo.fitted_noise`) just before the fit rasterises the same scene, and the
    encoding check after a fit prepares its targets again at the fitted values: the same
    mesh, camera and pixels."""
    held = _kept.get(what)
    if held is not None and held[0] == key:
        return held[1]
    value = compute()
    _kept[what] = (key, value)
    return value


def _visibility(scene: jp.Scene, buckets: bool = True, key=None):
    """(the scene whose geometry was rasterised: its mesh padded unless `buckets` is off,
    its `Visibility`, the (H, W) bool coverage with row 0 at the top, read-only); the
    last one kept (`_last`), by the values of the mesh and camera (`key`: their
    `_geometry_key`, computed if not given)."""
    def compute():
        geometry = jp.pad_scene(scene) if buckets else scene
        vis, _, _ = jp.visibility_stage(geometry.mesh, geometry.camera, scene.width, scene.height)
        # Visibility is in OpenGL's row order (bottom row first); targets are top row first.
        coverage = np.flipud(np.asarray(vis.coverage).reshape(scene.height, scene.width))
        coverage.flags.writeable = False
        return geometry, vis, coverage

    return _last("visibility", _geometry_key(scene, buckets) if key is None else key, compute)


def _residual(clamped, colour_unclamped, target, weight):
    high = target >= 1.0
    low = target <= 0.0
    r = jnp.where(high, jnp.minimum(colour_unclamped - 1.0, 0.0),
                  jnp.where(low, jnp.maximum(colour_unclamped, 0.0), clamped - target))
    return r * jnp.sqrt(weight)[..., None]
