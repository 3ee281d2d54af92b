"""Shading: `Fragments` + lights + material -> colour, without re-rasterising.

`surface` gathers, once per geometry and camera, the eye-space points and normals at
which the lighting equation is evaluated; `shade_surface` evaluates it. A fit that only
changes materials and lights calls `shade_surface` per step, so a step never rasterises;
in "phong" and "flat" shading its cost does not depend on the triangle count at all.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._camera import Camera
from ._lighting import SPECULAR_MODELS, Terms, lighting
from ._lights import Light, LightModel, Material
from ._limits import SHADINGS as SHADINGS  # (flat, gouraud, phong)
from ._math import normalize, safe_normalize, weighted3
from ._mesh import Mesh
from ._raster import Fragments
from ._texture import sample


class Surface(eqx.Module):
    """The geometry that lighting needs, in eye coordinates.

    For "flat" and "phong" shading the equation is evaluated per pixel (N = H * W); for
    "gouraud" per vertex (N = V) and the clamped colours are then interpolated.

    Fields:
        points: (N, 3) eye-space positions where lighting is evaluated.
        normals: (N, 3) eye-space unit normals there (zero where undefined).
        pixel_vertices: (H, W, 3) int vertex indices of each pixel's triangle (gouraud).
        pixel_weights: (H, W, 3) perspective-correct barycentrics (gouraud).
        front_facing: (H, W) bool.
        coverage: (H, W) bool.
        view: (4, 4) the world -> eye matrix, to move lights into eye space.
        shading: static, one of "flat", "gouraud", "phong".
        material_index: (N,) int, which of the scene's materials each point has (its
            face's, `Mesh.face_material`), or None for a mesh of one material.
        texcoords: (H * W, 2) perspective-correct texture coordinates (s, t) of each pixel
            (`Mesh.texcoords` interpolated with the pixel's barycentrics; zero where
            nothing is drawn), or None for a mesh without texture coordinates.
        colors: (N, 4) the vertex colour at each lit point (`Mesh.vertex_colors`: per
            vertex in gouraud, interpolated per pixel in phong, the provoking vertex's in
            flat), or None.
    """

    points: Float[Array, "N 3"]
    normals: Float[Array, "N 3"]
    pixel_vertices: Int[Array, "H W 3"]
    pixel_weights: Float[Array, "H W 3"]
    front_facing: Bool[Array, "H W"]
    coverage: Bool[Array, "H W"]
    view: Float[Array, "4 4"]
    shading: str = eqx.field(static=True)
    material_index: Int[Array, " N"] | None = None
    texcoords: Float[Array, "P 2"] | None = None
    colors: Float[Array, "N 4"] | None = None


def select_pixels(surf: Surface, pixels) -> Surface:
    """A `Surface` restricted to some pixels, as an (N, 1) "image".

    Args:
        surf: a full (H, W) surface.
        pixels: (N,) int flat indices (row * W + column) into the image, static-length.

    Shading the result costs only the N pixels (plus the vertices, in gouraud shading):
    this is what a fit uses, since pixels the mesh does not cover carry no information.
    """
    pixels = jnp.asarray(pixels, jnp.int32)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])[pixels][:, None]
    index, colors = surf.material_index, surf.colors
    if surf.shading == "gouraud":
        points, normals = surf.points, surf.normals
    else:
        points, normals = surf.points[pixels], surf.normals[pixels]
        index = None if index is None else index[pixels]
        colors = None if colors is None else colors[pixels]
    texcoords = None if surf.texcoords is None else surf.texcoords[pixels]
    return Surface(points, normals, flat(surf.pixel_vertices), flat(surf.pixel_weights),
                   flat(surf.front_facing), flat(surf.coverage), surf.view, surf.shading, index,
                   texcoords, colors)


def _clamp01(c):
    """Clamp to [0, 1]; the derivative is 1 up to and including 0 and 1, zero beyond.

    (jnp.clip would give half the derivative at exactly 0 or 1.)
    """
    return jnp.where(c > 1, 1.0, jnp.where(c < 0, 0.0, c))


def _check_shading(shading: str) -> None:
    if shading not in SHADINGS:
        raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")


def surface(fragments: Fragments, mesh: Mesh, camera: Camera, shading: str = "gouraud") -> Surface:
    """Eye-space points and normals for `shade_surface`, from rasterised `fragments`."""
    _check_shading(shading)
    view = camera.view_matrix()
    rot = view[:3, :3]
    points = mesh.vertices @ rot.T + view[:3, 3]
    # Normals go to eye space with the inverse transpose of the modelview; per vertex,
    # `normalize` (any nonzero normal, however short, is a direction, as in OpenGL).
    normals = normalize(mesh.normals @ jnp.linalg.inv(rot))
    covered = fragments.coverage
    face = jnp.where(covered, fragments.triangle, 0)
    corners = mesh.faces[face]  # (H, W, 3)
    weights = fragments.barycentric
    h, w = face.shape
    texcoords = None
    if mesh.texcoords is not None:
        # The barycentrics are perspective-correct: s and t interpolate as GL's s/q, t/q.
        texcoords = weighted3(weights, mesh.texcoords[mesh.face_texcoords[face]]).reshape(h * w, 2)
    colors = mesh.vertex_colors
    if shading == "gouraud":
        index = None
        if mesh.face_material is not None:
            # Per vertex: the vertices of a multi-material mesh belong to one material each.
            index = jnp.zeros(points.shape[0], jnp.int32).at[mesh.faces].set(
                jnp.broadcast_to(mesh.face_material[:, None], mesh.faces.shape))
        return Surface(points, normals, corners, weights, fragments.front_facing, covered,
                       view, shading, index, texcoords, colors)
    if shading == "phong":
        p = weighted3(weights, points[corners])
        n = safe_normalize(weighted3(weights, normals[corners]))
    else:  # flat: the geometric face normal, lit at the provoking (last) vertex
        p = points[corners][..., 2, :]
        # The edges are taken in world coordinates and the normal moved to eye space as
        # normals are: eye-space points carry the view's translation, and on a small
        # triangle far from the eye their differences lose most of their digits to it.
        # Per face, with `normalize` (a triangle of edges 1e-10 has a cross product whose
        # squared length underflows), then gathered per pixel.
        tri = mesh.vertices[mesh.faces]
        n = normalize(jnp.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])) @ jnp.linalg.inv(rot)
        n = safe_normalize(n[face])
    if colors is not None:  # phong: interpolated; flat: the provoking (last) vertex's
        colors = (weighted3(weights, colors[corners]) if shading == "phong" else colors[corners][..., 2, :])
        colors = colors.reshape(h * w, 4)
    zeros = jnp.zeros_like(corners)
    index = None if mesh.face_material is None else mesh.face_material[face].reshape(h * w)
    return Surface(p.reshape(h * w, 3), n.reshape(h * w, 3), zeros, jnp.zeros_like(weights),
                   fragments.front_facing, covered, view, shading, index, texcoords, colors)


class _Colours(NamedTuple):
    """A material's glMaterial colours without its texture: what `lighting` reads."""

    ambient: Array
    diffuse: Array
    specular: Array
    emission: Array
    shininess: Array


def _colours(m: Material) -> _Colours:
    return _Colours(m.ambient, m.diffuse, m.specular, m.emission, m.shininess)


def _light_points(points, normals, front, material, back_material, lights, light_model,
                  specular_model, spot_edge_deg, terms, index=None, colors=None, separate=False):
    """Unclamped RGBA (N, 4) at N points; `front` (N,) chooses material and normal side;
    `index` (N,), for stacked materials (M, ...), which one each point has; `colors`
    (N, 4), vertex colours that replace ambient and diffuse (glColorMaterial(
    GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE)). `separate` (static): (primary (N, 4),
    secondary (N, 3)) instead, GL_SEPARATE_SPECULAR_COLOR's two colours."""
    material, back_material = _colours(material), _colours(back_material)

    def one(p, n, is_front, k, c):
        front_m, back_m = material, back_material
        if k is not None:
            front_m, back_m = (jax.tree.map(lambda f: f[k], m) for m in (material, back_material))
        if c is not None:
            front_m, back_m = (m._replace(ambient=c, diffuse=c) for m in (front_m, back_m))
        if light_model.two_side:
            mat = jax.tree.map(lambda f, b: jnp.where(is_front, f, b), front_m, back_m)
            n = jnp.where(is_front, n, -n)
        else:
            mat = front_m
        return lighting(p, n, mat, lights, light_model.ambient,
                        local_viewer=light_model.local_viewer,
                        specular_model=specular_model, spot_edge_deg=spot_edge_deg, terms=terms,
                        separate=separate)
    return jax.vmap(one)(points, normals, front, index, colors)


def shade_surface(surf: Surface, lights: Light, material: Material, light_model: LightModel,
                  *, back_material: Material | None = None, specular_model: str = "blinn",
                  background=(0.0, 0.0, 0.0, 0.0), clamp: bool = True,
                  spot_edge_deg: float = 0.0, terms: Terms = Terms()) -> Float[Array, "H W 4"]:
    """Evaluate OpenGL lighting over a `Surface` and return the RGBA image.

    Args:
        surf: from `surface`.
        lights: (L,)-stacked lights in world coordinates.
        material: the front material (and the back one, unless `back_material` is given
            and two-sided lighting is on).
        light_model: global ambient, local viewer, two-sided lighting.
        back_material: material for back faces under two-sided lighting.
        specular_model: "blinn" (OpenGL) or "phong".
        background: (4,) RGBA where nothing is drawn.
        clamp: clamp colours to [0, 1] as OpenGL does (in gouraud shading per vertex
            before interpolation, and the interpolated colour again, so that rounding never
            leaves the range). `clamp=False` returns the unclamped colour, whose gradient
            survives in saturated pixels; use it in fitting residuals that treat saturated
            target pixels as censored.
        spot_edge_deg: optional smooth spot-cone edge width, degrees; 0 is OpenGL.
        terms: which parts of the lighting equation to compile (`Terms`; default all).

    Returns:
        (H, W, 4) float image, row 0 at the top.

    The clamp's derivative is zero in a saturated channel; background pixels have zero
    derivative with respect to every lighting parameter.
    """
    clamped, unclamped = shade_surface_both(
        surf, lights, material, light_model, back_material=back_material,
        specular_model=specular_model, background=background, spot_edge_deg=spot_edge_deg, terms=terms)
    return clamped if clamp else unclamped


def shade_surface_both(surf: Surface, lights: Light, material: Material, light_model: LightModel,
                       *, back_material: Material | None = None, specular_model: str = "blinn",
                       background=(0.0, 0.0, 0.0, 0.0), spot_edge_deg: float = 0.0,
                       terms: Terms = Terms()):
    """(clamped, unclamped) images of `shade_surface` from one evaluation of the lighting:
    what a fitting residual with censored saturated pixels needs (in gouraud shading the
    clamped image is not the clip of the unclamped one: OpenGL clamps per vertex)."""
    if specular_model not in SPECULAR_MODELS:
        raise ValueError(f"specular_model must be one of {SPECULAR_MODELS}, got {specular_model!r}")
    back_material = material if back_material is None else back_material
    eye_lights = lights.to_eye(surf.view)
    background = jnp.asarray(background, dtype=surf.points.dtype)
    h, w = surf.coverage.shape
    maps = _maps(material, surf)
    separate = maps is not None
    light = lambda points, normals, front: _light_points(points, normals, front, material, back_material,
                                                         eye_lights, light_model, specular_model,
                                                         spot_edge_deg, terms, surf.material_index,
                                                         surf.colors, separate)
    if surf.shading == "gouraud":
        n_vert = surf.points.shape[0]
        interpolate = lambda c: weighted3(surf.pixel_weights, c[surf.pixel_vertices])
        # Clamped per vertex, interpolated, and clipped to [0, 1] again, as OpenGL clamps
        # the fragment colour too: weights that sum to 1 only to rounding, or are slightly
        # negative at a pixel centre that the snapped triangle covers and the exact one
        # does not, take an interpolation of values in [0, 1] a little outside it (seen:
        # 1 + 1 ulp, and 1.00013 on the bunny). In a gradient it costs the forward
        # interpolation, which a loss that reads the image (every fit's) computes anyway;
        # the gradient of a plain sum of the image needed none (+45% there, 512x512).
        clamped = lambda c: _clamp01(interpolate(_clamp01(c)))
        # The vertex colours are computed once and then gathered: left to itself XLA fuses
        # the lighting into the gather, and lights each vertex again for every pixel
        # corner that reads it (~30x the vertices; in a Jacobian, for every tangent too).
        lit = lambda front: jax.lax.optimization_barrier(light(surf.points, surf.normals, front))
        if separate:
            # GL_SEPARATE_SPECULAR_COLOR: both colours clamped per vertex and interpolated;
            # the texel per fragment (`_textured`).
            pixel_index = None if surf.material_index is None else surf.material_index[surf.pixel_vertices[..., 0]]
            texel = _texels(maps, surf.texcoords, pixel_index, (h, w))
            both = lambda ps: _textured(*(interpolate(_clamp01(c)) for c in ps), *(interpolate(c) for c in ps),
                                        texel, clamped(ps[0] + jnp.pad(ps[1], ((0, 0), (0, 1)))),
                                        interpolate(ps[0] + jnp.pad(ps[1], ((0, 0), (0, 1)))))
            images = list(both(lit(jnp.ones(n_vert, bool))))
            if light_model.two_side:
                backs = both(lit(jnp.zeros(n_vert, bool)))
                images = [jnp.where(surf.front_facing[..., None], f, b) for f, b in zip(images, backs)]
        else:
            front = lit(jnp.ones(n_vert, bool))
            images = [clamped(front), interpolate(front)]
            if light_model.two_side:
                back = lit(jnp.zeros(n_vert, bool))
                backs = [clamped(back), interpolate(back)]
                images = [jnp.where(surf.front_facing[..., None], f, b) for f, b in zip(images, backs)]
    elif separate:
        primary, secondary = light(surf.points, surf.normals, surf.front_facing.reshape(-1))
        texel = _texels(maps, surf.texcoords, surf.material_index, (h, w))
        primary, secondary = primary.reshape(h, w, 4), secondary.reshape(h, w, 3)
        summed = primary + jnp.pad(secondary, ((0, 0), (0, 0), (0, 1)))
        images = _textured(_clamp01(primary), _clamp01(secondary), primary, secondary, texel,
                           _clamp01(summed), summed)
    else:
        colour = light(surf.points, surf.normals, surf.front_facing.reshape(-1)).reshape(h, w, 4)
        images = [_clamp01(colour), colour]
    return tuple(jnp.where(surf.coverage[..., None], image, background) for image in images)


def _maps(material: Material, surf: Surface):
    """The material's texture maps as a tuple (one entry per material, `Texture` or None),
    or None where nothing is textured: no map, or a mesh without texture coordinates."""
    maps = material.diffuse_map
    if maps is None or surf.texcoords is None:
        return None
    return maps if isinstance(maps, tuple) else (maps,)


def _texels(maps, texcoords, pixel_index, shape):
    """(H, W, 4) texel of each pixel, and (H, W, 1) whether its material has a map; a
    pixel of a material without one gets texel 1 (unused: see `_textured`).

    With several maps each is sampled at every pixel and the pixel's own is kept: a
    gather of 4 texels per pixel and map, whose gradient is a scatter-add of as many."""
    texel = jnp.ones(texcoords.shape[:1] + (4,), texcoords.dtype)
    has = jnp.zeros(texcoords.shape[:1], bool)
    for k, texture in enumerate(maps):
        if texture is None:
            continue
        if pixel_index is None:
            return sample(texture, texcoords).reshape(shape + (4,)), None
        mine = pixel_index.reshape(-1) == k
        texel = jnp.where(mine[:, None], sample(texture, texcoords), texel)
        has = has | mine
    return texel.reshape(shape + (4,)), has.reshape(shape + (1,))


def _textured(primary_c, secondary_c, primary, secondary, texel_has, plain_c, plain):
    """(clamped, unclamped) colours of GL_MODULATE and GL_SEPARATE_SPECULAR_COLOR:
    clamp(clamp(primary) * texel + clamp(secondary)), alpha clamp(primary) alpha * texel
    alpha, from the clamped colours (`primary_c` (..., 4), `secondary_c` (..., 3), already
    interpolated in gouraud) and the unclamped ones; where the pixel's material has no map
    (`texel_has`'s mask), the untextured colours `plain_c` and `plain` (the sum, as OpenGL
    draws a material without texturing, in GL_SINGLE_COLOR)."""
    texel, has = texel_has
    modulate = lambda p, s: jnp.concatenate([p[..., :3] * texel[..., :3] + s, p[..., 3:] * texel[..., 3:]], -1)
    out = [_clamp01(modulate(primary_c, secondary_c)), modulate(primary, secondary)]
    if has is not None:
        out = [jnp.where(has, o, c) for o, c in zip(out, (plain_c, plain))]
    return out


def shade(fragments: Fragments, mesh: Mesh, camera: Camera, lights: Light, material: Material,
          light_model: LightModel, *, shading: str = "gouraud", **kwargs) -> Float[Array, "H W 4"]:
    """`shade_surface(surface(fragments, mesh, camera, shading), ...)`: see there."""
    return shade_surface(surface(fragments, mesh, camera, shading), lights, material,
                         light_model, **kwargs)
