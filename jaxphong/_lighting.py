"""The OpenGL fixed-function lighting equation (OpenGL 2.1, section 2.14.1), in eye space.

    c = e_cm + a_cm * a_cs
        + sum_i att_i * spot_i * (a_cm * a_cli + (n.L_i)+ d_cm * d_cli
                                  + f_i ((n.h_i)+)^s_rm s_cm * s_cli)

Where the derivative is defined (this is what a fitting residual sees). The rule at every
kink: the derivative is the one-sided derivative of the side where the model is smooth
(not constant), or zero where the model is flat by definition (a saturated channel, a
point outside the spot cone, the unlit side of the specular switch). Values and
derivatives are finite everywhere, degenerate inputs included.

- emission, material ambient, global ambient, light ambient: linear, smooth everywhere.
- material and light diffuse: smooth; multiplied by (n.L)+, so zero where n.L <= 0.
- material and light specular: smooth; zero where n.L <= 0 (f_i = 0) or n.h <= 0
  (except at shininess 0, where the term is 1 wherever n.L > 0).
- shininess: d/ds (n.h)^s = log(n.h) (n.h)^s for n.h > 0; zero where n.h <= 0 or n.L <= 0.
- light position and direction: smooth where n.L != 0 and n.h != 0. At n.L = 0 the
  diffuse term has a kink: its derivative there is the lit side's, n.dL (the unlit side
  is flat). The specular term jumps there (f_i = 0 at n.L = 0, as OpenGL defines it), so
  its derivative is the unlit side's, zero. At n.h = 0 (or n.r = 0) the derivative of
  (n.h)^s with respect to the base is taken as zero: the smooth side's limit for s > 1
  (for 0 < s < 1 that limit is infinite; zero keeps it finite). A light exactly at a
  surface point has L = 0 and gives zero diffuse and specular and finite gradients.
- attenuation k0, k1, k2: smooth, d att / d k_j = -d^j att^2 for positional lights; zero
  for directional lights, where attenuation does not apply.
- spot exponent: log(x) x^e inside the cone, zero outside. Spot direction: smooth inside
  the cone, zero outside.
- spot cutoff: with the hard cone (OpenGL's), the derivative is zero almost everywhere
  (the cone edge is a step). Pass `spot_edge_deg > 0` for a smoothstep ramp of that
  angular width just inside the cone edge, which makes the cutoff fittable; 0 (the
  default) is exactly OpenGL.
- spot direction at the cone edge (x = cos(cutoff), which OpenGL counts as inside): the
  inside derivative.
- everything: the final clamp to [0, 1] is applied by the shading functions, not here;
  its derivative is zero for a saturated channel (strictly above 1 or below 0) and the
  unclamped derivative at exactly 0 or 1.

As in Mesa, spot and attenuation apply only to positional lights (w != 0).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._lights import Light, Material
from ._math import dot3, gl_pow, safe_norm, safe_normalize

# Smallest attenuation denominator: a light sitting on a surface point with k0 = 0 would
# divide by zero; this caps its attenuation at 1e6 (then clamped by the colour clamp).
_MIN_ATTENUATION_DENOMINATOR = 1e-6

from ._limits import SPECULAR_MODELS as SPECULAR_MODELS  # (blinn, phong)


@dataclasses.dataclass(frozen=True)
class Terms:
    """Which parts of the lighting equation a scene uses: static, so that the compiled
    renderer contains only those (a flag set to False removes that work from the graph).

    Fields:
        positional: some light has w != 0 (else every light is directional: no distance,
            no attenuation, no spot cone).
        attenuation: some positional light has (k0, k1, k2) != (1, 0, 0).
        spot: some positional light has a spot cutoff other than 180.
        specular: some material has a specular colour that meets a light's specular
            colour (else no half vector, no power).

    The default, every flag True, is the whole equation and is always right. A False
    flag is a promise about the values: `needed_terms` reads them off a scene, and
    `Terms.union` adds what free parameters of a fit may switch on. Rendering a scene
    whose values break a promise drops that part of the equation.
    """

    positional: bool = True
    attenuation: bool = True
    spot: bool = True
    specular: bool = True

    def union(self, other: "Terms") -> "Terms":
        return Terms(*(a or b for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other))))

    @staticmethod
    def none() -> "Terms":
        return Terms(False, False, False, False)


def _smoothstep(t):
    t = jnp.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def light_contribution(point: Float[Array, "3"], normal: Float[Array, "3"],
                       material: Material, light: Light, *, local_viewer: bool,
                       specular_model: str, spot_edge_deg: float = 0.0,
                       terms: Terms = Terms(), separate: bool = False) -> Float[Array, "3"]:
    """One light's term att * spot * (ambient + diffuse + specular) at one point, RGB.

    `separate` (static): return (att * spot * (ambient + diffuse), att * spot * specular),
    the light's parts of the primary and secondary colours of GL_SEPARATE_SPECULAR_COLOR.

    Args:
        point: (3,) eye-space position of the lit point.
        normal: (3,) eye-space unit normal (zero is allowed: no diffuse or specular).
        material: the material of the face being lit (unbatched `Material`).
        light: one light in eye coordinates (a `Light` whose fields have no L axis), from
            `Light.to_eye`, or else with a directional light's direction and the spot
            direction of ordinary length (see `safe_normalize`).
        local_viewer, specular_model, spot_edge_deg, terms: see `lighting`.
    """
    if specular_model not in SPECULAR_MODELS:
        raise ValueError(f"specular_model must be one of {SPECULAR_MODELS}, got {specular_model!r}")
    pos = light.position
    # `Light.to_eye` has made a directional light's direction and the spot direction unit
    # vectors (with `normalize`, which takes any nonzero vector, however short: OpenGL
    # normalises [1e-20, 1e-20, 1e-20, 0] to a direction), once per light; normalised
    # here per point (`normalize` here would be evaluated at every point: +50% phong).
    if terms.positional:
        directional = pos[3] == 0
        w = jnp.where(directional, 1.0, pos[3])
        to_light = jnp.where(directional, pos[:3], pos[:3] / w - point)
    else:
        to_light = pos[:3]
    L = safe_normalize(to_light)
    # Each factor below is built only when the scene uses it (see `Terms`): a scene of
    # directional lights compiles no distance, attenuation or cone.
    factor = jnp.ones((), point.dtype)
    if terms.positional and terms.attenuation:
        d = safe_norm(to_light)
        denom = (light.constant_attenuation + light.linear_attenuation * d
                 + light.quadratic_attenuation * d * d)
        denom = jnp.where(denom > _MIN_ATTENUATION_DENOMINATOR, denom, _MIN_ATTENUATION_DENOMINATOR)
        factor = jnp.where(directional, 1.0, 1.0 / denom)
    if terms.positional and terms.spot:
        x = -dot3(L, safe_normalize(light.spot_direction))
        cos_cut = jnp.cos(jnp.deg2rad(light.spot_cutoff))
        inside = x >= cos_cut
        spot = jnp.where(inside, gl_pow(x, light.spot_exponent), 0.0)
        if spot_edge_deg > 0:
            cos_in = jnp.cos(jnp.deg2rad(jnp.maximum(light.spot_cutoff - spot_edge_deg, 0.0)))
            ramp_width = jnp.maximum(cos_in - cos_cut, 1e-12)
            spot = spot * _smoothstep((x - cos_cut) / ramp_width)
        no_spot = (light.spot_cutoff == 180) | directional
        factor = factor * jnp.where(no_spot, 1.0, spot)

    n_dot_l = dot3(normal, L)
    ambient = material.ambient[:3] * light.ambient[:3]
    # (n.L)+ with the lit side's derivative at n.L = 0 (jnp.maximum would halve it there).
    diffuse = jnp.where(n_dot_l >= 0, n_dot_l, 0.0) * material.diffuse[:3] * light.diffuse[:3]
    colour = ambient + diffuse
    if terms.specular:
        lit = n_dot_l > 0
        if local_viewer:
            E = safe_normalize(-point)
        else:
            E = jnp.array([0.0, 0.0, 1.0], dtype=point.dtype)
        if specular_model == "blinn":
            cos_spec = dot3(normal, safe_normalize(L + E))
        else:
            reflected = 2.0 * n_dot_l * normal - L
            cos_spec = dot3(E, reflected)
        spec = jnp.where(lit, gl_pow(cos_spec, material.shininess), 0.0)
        specular = spec * material.specular[:3] * light.specular[:3]
        if separate:
            return factor * colour, factor * specular
        colour = colour + specular
    if separate:
        return factor * colour, jnp.zeros_like(colour)
    return factor * colour


def lighting(point: Float[Array, "3"], normal: Float[Array, "3"], material: Material,
             lights: Light, global_ambient: Float[Array, "4"], *, local_viewer: bool,
             specular_model: str = "blinn", spot_edge_deg: float = 0.0,
             terms: Terms = Terms(), separate: bool = False) -> Float[Array, "4"]:
    """The unclamped OpenGL colour of one point lit by all `lights` (eye coordinates).

    Args:
        point: (3,) eye-space position.
        normal: (3,) eye-space unit normal, already reversed for a back face under
            two-sided lighting.
        material: the face's material.
        lights: (L,)-stacked lights, already in eye coordinates (`Light.to_eye`).
        global_ambient: (4,) the light model's ambient a_cs.
        local_viewer: glLightModel's GL_LIGHT_MODEL_LOCAL_VIEWER.
        specular_model: "blinn" (OpenGL's half vector) or "phong" (reflection vector).
        spot_edge_deg: width in degrees of an optional smooth spot edge; 0 is OpenGL.
        terms: the parts of the equation to build (`Terms`); the default is all of them.
        separate: static; True returns the two colours of GL_SEPARATE_SPECULAR_COLOR,
            (primary (4,): emission, ambient and diffuse, alpha the diffuse alpha;
            secondary (3,): the specular sum), whose sum is the colour.

    Returns:
        (4,) RGBA, not clamped; alpha is the material's diffuse alpha.
    """
    per_light = jax.vmap(
        lambda light: light_contribution(point, normal, material, light,
                                         local_viewer=local_viewer,
                                         specular_model=specular_model,
                                         spot_edge_deg=spot_edge_deg, terms=terms,
                                         separate=separate))(lights)
    base = material.emission[:3] + material.ambient[:3] * global_ambient[:3]
    if separate:
        primary, secondary = per_light
        return jnp.concatenate([base + primary.sum(0), material.diffuse[3:4]]), secondary.sum(0)
    rgb = base + per_light.sum(0)
    return jnp.concatenate([rgb, material.diffuse[3:4]])


def needed_terms(lights: Light, materials: "list[Material]") -> Terms:
    """The `Terms` that these (concrete, not traced) lights and materials use."""
    pos = np.asarray(lights.position)
    positional = pos[:, 3] != 0
    k = np.stack([np.asarray(lights.constant_attenuation), np.asarray(lights.linear_attenuation),
                  np.asarray(lights.quadratic_attenuation)], axis=1)
    attenuation = bool(np.any(positional & np.any(k != np.array([1.0, 0.0, 0.0]), axis=1)))
    spot = bool(np.any(positional & (np.asarray(lights.spot_cutoff) != 180)))
    light_spec = np.asarray(lights.specular)[:, :3]
    # A material may be stacked (M, 4): a mesh of several materials.
    specular = any(bool(np.any(np.asarray(m.specular).reshape(-1, 1, 4)[..., :3] * light_spec != 0))
                   for m in materials)
    return Terms(bool(np.any(positional)), attenuation, spot, specular)
