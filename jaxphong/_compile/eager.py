"""The renderer's public names as called eagerly: each pure function of the pipeline,
wrapped once here.

A call decides once whether it is traced (any argument a JAX tracer: inside `jit`, `grad`,
`vmap`). Traced, it is the pure function, which the caller's trace compiles. Not traced,
it runs as compiled programs: JAX would otherwise compile and dispatch each of a
rasterisation's ~200 operations on its own (~15 s on first use). `render`,
`visibility_stage` and `surface_at` run as kept programs (`kept.run`: traced once, kept on
disk with the compilation cache) on the mesh padded to its shape bucket (`buckets`), so
that a new mesh, camera or light of similar size compiles nothing new; the stages called
alone (`rasterize`, `rasterize_scene`, `scene_surface`, `shade_scene`,
`shade_scene_both`) as one program each per input shapes and settings (`jit.filter_jit`).
"""

from __future__ import annotations

import functools
import textwrap

from .. import _raster, _render, _shading
from .._arrays import is_traced
from .._raster import Visibility
from .._shading import Surface
from . import kept
from .buckets import bucket_size, pad_scene
from .jit import filter_jit


def _public(pure, note: str):
    """`pure`'s name, signature and docstring, with `note` (what an eager call does) added."""
    def wrap(eager):
        functools.update_wrapper(eager, pure)
        eager.__doc__ = (pure.__doc__ or "").rstrip() + "\n\n" + textwrap.fill(
            note, 92, initial_indent="    ", subsequent_indent="    ")
        eager.__module__ = "jaxphong"
        return eager
    return wrap


_KEPT_NOTE = ("Called eagerly (no argument traced), it runs as compiled programs kept with the "
              "compilation cache, the mesh padded to its size bucket (`pad_mesh`), so that a new "
              "mesh, camera or light of similar size compiles nothing new.")
_COMPILED_NOTE = ("Called eagerly (no argument traced), it runs as one compiled program per input "
                  "shapes and settings.")


def _what(width: int, height: int, shading: str | None = None) -> str:
    """What the first-compile notice says is compiled."""
    return f"the renderer for {int(width)}x{int(height)}" + (f" {shading}" if shading else "")


def _visibility_parts(mesh, camera, width: int, height: int):
    vis, order, n_covered = _render.visibility_stage(mesh, camera, width, height)
    return (*vis, order, n_covered)


def _visibility(mesh, camera, width: int, height: int, what: str):
    out = kept.run("visibility", _visibility_parts, (mesh, camera, int(width), int(height)), what=what)
    return Visibility(*out[:5]), out[5], out[6]


def _shade_parts(scene, vis, order, n_covered, size: int, clamp: bool, spot_edge_deg: float):
    return (_render.shade_packed(scene, vis, order, n_covered, size, clamp=clamp, spot_edge_deg=spot_edge_deg),)


def _surface_parts(mesh, camera, vis, pixels, width: int, height: int, shading: str):
    surf = _render.surface_at(mesh, camera, vis, pixels, width, height, shading)
    return (surf.points, surf.normals, surf.pixel_vertices, surf.pixel_weights, surf.front_facing,
            surf.coverage, surf.view) + tuple(x for x in (surf.material_index, surf.texcoords, surf.colors)
                                              if x is not None)  # each there or not, as the mesh says


@_public(_render.render, _KEPT_NOTE + " Two programs: visibility (per image size and mesh "
         "size bucket), then the lighting of the covered pixels in a buffer of `bucket_size` of "
         "their count (to float32 rounding the image of one program; bit for bit where both use "
         "one buffer size).")
def render(scene, *, clamp: bool = True, spot_edge_deg: float = 0.0):
    if is_traced(scene):
        return _render.render(scene, clamp=clamp, spot_edge_deg=spot_edge_deg)
    padded = pad_scene(scene).replace(mesh_path=None)  # (a static field: it would key the program)
    what = _what(scene.width, scene.height, scene.shading)
    vis, order, n_covered = _visibility(padded.mesh, padded.camera, scene.width, scene.height, what)
    size = min(bucket_size(int(n_covered)), scene.width * scene.height)
    return kept.run("shade", _shade_parts, (padded, vis, order, n_covered, size, bool(clamp), float(spot_edge_deg)),
                    what=what)[0]


@_public(_render.visibility_stage, "Called eagerly (no argument traced), it runs as a compiled "
         "program kept with the compilation cache, per image size and mesh size: pad the mesh "
         "(`pad_mesh`) so that renders and fits of meshes of similar size share it.")
def visibility_stage(mesh, camera, width: int, height: int):
    if is_traced((mesh, camera)):
        return _render.visibility_stage(mesh, camera, width, height)
    return _visibility(mesh, camera, width, height, _what(width, height))


@_public(_render.surface_at, "Called eagerly (no argument traced), it runs as a compiled "
         "program kept with the compilation cache, per mesh size, pixel count, image size and "
         "shading: pad the mesh and the pixels to buckets (`pad_mesh`, `bucket_size`) so that "
         "problems of similar size share it.")
def surface_at(mesh, camera, vis: Visibility, pixels, width: int, height: int, shading: str) -> Surface:
    if is_traced((mesh, camera, vis, pixels)):
        return _render.surface_at(mesh, camera, vis, pixels, width, height, shading)
    out = kept.run("surface", _surface_parts, (mesh, camera, vis, pixels, int(width), int(height), str(shading)),
                   what=_what(width, height, shading))
    rest = iter(out[7:])
    return Surface(*out[:7], shading, *(None if x is None else next(rest)
                                        for x in (mesh.face_material, mesh.texcoords, mesh.vertex_colors)))


_rasterize = filter_jit(_raster.rasterize)
_surface = filter_jit(_shading.surface)
_shade = filter_jit(_shading.shade_surface)
_shade_both = filter_jit(_shading.shade_surface_both)


@_public(_raster.rasterize, _COMPILED_NOTE)
def rasterize(mesh, camera, width: int, height: int, *, tile: int = 8, small_tile: int = 4,
              chunk: int | None = None):
    if is_traced((mesh, camera)):
        return _raster.rasterize(mesh, camera, width, height, tile=tile, small_tile=small_tile, chunk=chunk)
    return _rasterize(mesh, camera, int(width), int(height), tile=tile, small_tile=small_tile, chunk=chunk)


@_public(_render.rasterize_scene, _COMPILED_NOTE)
def rasterize_scene(scene):
    return rasterize(scene.mesh, scene.camera, scene.width, scene.height)


@_public(_render.scene_surface, _COMPILED_NOTE + " (Rasterising, where it does, is a program of its own.)")
def scene_surface(scene, fragments=None):
    if is_traced((scene, fragments)):
        return _render.scene_surface(scene, fragments)
    if fragments is None:
        fragments = rasterize_scene(scene)
    return _surface(fragments, scene.mesh, scene.camera, scene.shading)


@_public(_render.shade_scene, _COMPILED_NOTE)
def shade_scene(scene, surf, *, clamp: bool = True, spot_edge_deg: float = 0.0):
    inputs = _render.shading_inputs(scene)
    if is_traced((surf, inputs)):
        return _render.shade_scene(scene, surf, clamp=clamp, spot_edge_deg=spot_edge_deg)
    return _shade(surf, clamp=clamp, spot_edge_deg=spot_edge_deg, **inputs)


@_public(_render.shade_scene_both, _COMPILED_NOTE)
def shade_scene_both(scene, surf, *, spot_edge_deg: float = 0.0):
    inputs = _render.shading_inputs(scene)
    if is_traced((surf, inputs)):
        return _render.shade_scene_both(scene, surf, spot_edge_deg=spot_edge_deg)
    return _shade_both(surf, spot_edge_deg=spot_edge_deg, **inputs)
