"""Free parameters: names as in the scene file, where they live in a `Scene`, and the
unconstrained form the optimiser works in."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from ._names import ARRAY_FIELDS as ARRAY_FIELDS
from ._names import SHORTHANDS as SHORTHANDS
from ._names import ParameterError as ParameterError
from ._names import check_exposure
from ._names import split_names as split_names
from ._resolve import resolve_names

MAX_SHININESS = jp.MAX_SHININESS  # OpenGL's bound for GL_SHININESS


# How each kind of value is kept unconstrained: colours and attenuations are >= 0
# (softplus); shininess lives in OpenGL's (0, 128) (a scaled logit, so that a highlight
# the images do not show cannot drive it to absurd values); positions and directions
# are free.
# Texels and vertex colours live in [0, 1] (a logit: the texture holds what the file can).
TRANSFORMS = ("softplus", "logit128", "identity", "logit1")
SOFTPLUS_START = 0.02

@dataclasses.dataclass(frozen=True)
class Param:
    """One free parameter.

    name: its scene-file name ("material.diffuse", "lights[0].linear_attenuation", ...).
    owner: "material", "back_material", "lights" or "light_model".
    field: the Module field ("diffuse", "linear_attenuation", ...).
    row: the light's index for owner "lights"; the material's index in a scene of several
        materials (stacked `Material`, see `Scene.material_names`); else None.
    index: which entries are free (RGB of a colour, xyz of a position); () for a scalar.
    transform: "softplus", "logit128", "identity" or "logit1" (a map's texels, in (0, 1)).
    target: for a per-target parameter (owner "exposure": target `target`'s gain, its
        field "gain"), the target it belongs to; None for one shared by every target.
    """

    name: str
    owner: str
    field: str
    row: int | None
    index: tuple | slice
    transform: str
    target: int | None = None

    def _where(self, scene):
        obj = getattr(scene, self.owner)
        return getattr(obj, self.field)

    def get(self, scene) -> jax.Array:
        if self.owner == "exposure":
            return jnp.ones(1, scene.material.diffuse.dtype)  # a scene is its own exposure
        value = self._where(scene)
        if not jp.is_traced(value):
            # Concrete (a fitted scene, a guess): indexed on the host, as `set` does; JAX's
            # indexing (and `jnp.asarray` of the result) would run a program per index.
            value = np.asarray(value)
            return jax.device_put(np.atleast_1d((value if self.row is None else value[self.row])[self.index]))
        if self.row is not None:
            value = value[self.row]
        return jnp.atleast_1d(value[self.index])

    def set(self, scene, value) -> "jp.Scene":
        if self.owner == "exposure":
            return expose(scene, value)
        full = self._where(scene)
        if not jp.is_traced((full, value)):
            # Concrete values (a fit's result): set on the host, compiling nothing.
            new, value = np.array(full), np.asarray(value)
            if self.row is not None and new.ndim == 1:
                new[self.row] = value.reshape(())
            elif self.row is not None:
                new[self.row][self.index] = value.reshape(new[self.row][self.index].shape)
            elif new.ndim:
                new[self.index] = value.reshape(new[self.index].shape)
            else:
                new = value.reshape(()).astype(new.dtype)
            return eqx.tree_at(self._where, scene, jax.device_put(new))
        if self.row is not None:
            row = full[self.row]
            row = row.at[self.index].set(value.reshape(row[self.index].shape)) if row.ndim else value.reshape(())
            new = full.at[self.row].set(row)
        else:
            new = full.at[self.index].set(value.reshape(full[self.index].shape)) if full.ndim else value.reshape(())
        return eqx.tree_at(self._where, scene, new)

    @property
    def components(self) -> list[str]:
        """Names of the scalar components, for reports: 'material.diffuse[r]', ..."""
        if self.index == ():
            return [self.name]
        labels = "rgb" if self.transform == "softplus" and self.field not in ("position",) else "xyz"
        return [f"{self.name}[{labels[i]}]" for i in range(3)]


def expose(scene, gain) -> "jp.Scene":
    """`scene` photographed `gain` times brighter: every light's ambient, diffuse and
    specular colour, the global ambient and the emission times `gain` (OpenGL's colour
    is linear in them before its clamp, so the image is `gain` times the light, clipped at
    1, as a camera's exposure scales the light before its sensor clips)."""
    traced = jp.is_traced(gain)
    g = jnp.reshape(gain, ()) if traced else float(np.asarray(gain).reshape(()))

    def scaled(x):
        if traced:
            return x.at[..., :3].multiply(g.astype(x.dtype))
        y = np.array(x)
        y[..., :3] *= g
        return jax.device_put(y)
    lights = scene.lights
    lights = eqx.tree_at(lambda l: (l.ambient, l.diffuse, l.specular), lights,
                         (scaled(lights.ambient), scaled(lights.diffuse), scaled(lights.specular)))
    out = scene.replace(lights=lights)
    out = eqx.tree_at(lambda s: s.light_model.ambient, out, scaled(scene.light_model.ambient))
    out = eqx.tree_at(lambda s: s.material.emission, out, scaled(scene.material.emission))
    if scene.back_material is not None:
        out = eqx.tree_at(lambda s: s.back_material.emission, out, scaled(scene.back_material.emission))
    return out


def exposures(n_targets: int) -> list[Param]:
    """The gains of targets 1 to n - 1 (target 0's is 1: a gain common to all is the lights'
    intensity), named "exposure[i]"."""
    check_exposure(n_targets)
    return [Param(f"exposure[{i}]", "exposure", "gain", None, (), "softplus", target=i)
            for i in range(1, n_targets)]


def to_unconstrained(param: Param, value):
    if param.transform == "softplus":
        # A guess at (or next to) the bound starts at SOFTPLUS_START instead: at 1e-6 the
        # softplus slope is 1e-6, the gradient vanishes and a solver stops at once
        # (seen: ks guessed 0 "converged" at 0 against a true 0.6).
        v = jnp.maximum(value, SOFTPLUS_START)
        return v + jnp.log(-jnp.expm1(-v))  # inverse softplus, stable
    if param.transform == "logit128":
        x = jnp.clip(value / MAX_SHININESS, 1e-6, 1 - 1e-6)
        return jnp.log(x) - jnp.log1p(-x)
    if param.transform == "logit1":
        # Kept off the bounds by as much as a 16-bit file resolves: at 1e-6 the slope of the
        # sigmoid vanishes and the texel could not move.
        x = jnp.clip(value, 1e-5, 1 - 1e-5)
        return jnp.log(x) - jnp.log1p(-x)
    return value


def from_unconstrained(param: Param, u):
    if param.transform == "softplus":
        return jax.nn.softplus(u)
    if param.transform == "logit128":
        return MAX_SHININESS * jax.nn.sigmoid(u)
    if param.transform == "logit1":
        return jax.nn.sigmoid(u)
    return u


def resolve(names, scene) -> list[Param]:
    """Turn user-facing names (with shorthands) into `Param`s for `scene`
    (`fitting._resolve.resolve_names`, which the command line runs before JAX loads).

    Raises:
        ParameterError: naming the unknown name, or the part the scene lacks.
    """
    return resolve_names(names, scene, Param)


def terms_for(params: list[Param]) -> jp.Terms:
    """The parts of the lighting equation that free parameters may switch on, whatever
    their starting values (a specular colour starting at zero still needs the specular
    term built)."""
    fields = {p.field for p in params}
    return jp.Terms(positional=False,
                    attenuation=any(f.endswith("attenuation") for f in fields),
                    spot=bool(fields & {"spot_direction", "spot_exponent"}),
                    specular=bool(fields & {"specular", "shininess"}))
