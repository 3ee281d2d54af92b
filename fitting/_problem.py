"""The problem a fit solves: free parameters shared by several targets, their residual
over all of them, and the kept programs that map the solver's unconstrained vector to
scene units.

One `Problem` serves every fit. Its free values are scalar parameters (colours,
shininess, light positions, exposures), whose components are the solver's unknowns
directly, and, where `arrays` is set, texture maps and vertex colours too (`fitting._maps.
Arrays`: the unknowns scaled, a smoothness prior, the taps of the vertex colours), which
the solver then treats matrix-free (`matrix_free`)."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from ._kept import kept_call
from ._maps import Arrays, get_map, is_array, set_map, shaded_vertex_colors
from ._params import from_unconstrained, to_unconstrained
from ._target import _residual


class Problem(eqx.Module):
    """Free parameters shared by several targets.

    Fields:
        targets: the `fitting._target.Target`s, one per image.
        params: static, the free `Param`s, in the order of the solver's unknowns.
        arrays: the parameterisation of free texture maps and vertex colours
            (`fitting._maps.Arrays`), or None where every free value is a scalar
            parameter (the unknowns are then its components, unconstrained).
    """

    targets: list
    params: tuple = eqx.field(static=True)
    arrays: Arrays | None = None

    @property
    def matrix_free(self) -> bool:
        """Whether the solver must not form the Jacobian (`fitting._loop`): with maps or
        vertex colours free it has a column per texel or vertex channel."""
        return self.arrays is not None

    def sizes(self) -> list[int]:
        """Unknowns per parameter: its components; a map's h*w*3, vertex colours' V*3."""
        if self.arrays is None:
            return [len(p.components) for p in self.params]
        return self.arrays.sizes(self.params)

    def natural(self, u: jax.Array) -> list[jax.Array]:
        """The solver's vector (n,) -> per-parameter values in scene units (maps and vertex
        colours whole, with their alpha)."""
        if self.arrays is not None:
            return self.arrays.natural(self.params, u)
        out, start = [], 0
        for p in self.params:
            n = len(p.components)
            out.append(from_unconstrained(p, u[start:start + n]))
            start += n
        return out

    def initial(self) -> jax.Array:
        """The solver's vector at the start: the values of the first target's scene."""
        if self.arrays is not None:
            return self.arrays.initial(self.params)
        return jnp.concatenate([to_unconstrained(p, p.get(self.targets[0].scene)) for p in self.params])

    def scene_with(self, scene: jp.Scene, values: Sequence[jax.Array], index: int | None = None) -> jp.Scene:
        """`scene` with the free parameters set to `values` (scene units); a per-target
        parameter (an exposure) only in the scene of target `index`; vertex colours in
        its mesh."""
        for p, v in zip(self.params, values):
            if p.field == "vertex_colors":
                colors = scene.mesh.vertex_colors
                scene = eqx.tree_at(lambda s: s.mesh.vertex_colors, scene, jnp.asarray(v, colors.dtype))
            else:
                scene = _set(scene, p, v, index)
        return scene

    def shaded(self, values, i: int):
        """Target `i`'s (scene, surface) with the free parameters set to `values`: vertex
        colours go to the surface it shades (the scene's mesh is not read again)."""
        t = self.targets[i]
        scene, surface = t.scene, t.surface
        for p, v in zip(self.params, values):
            if p.field == "vertex_colors":
                surface = shaded_vertex_colors(surface, self.arrays.taps[i], v)
            else:
                scene = _set(scene, p, v, i)
        return scene, surface

    def target_residual(self, values, i: int) -> jax.Array:
        """Target `i`'s residual (N, 1, 3) at `values` (scene units)."""
        scene, surface = self.shaded(values, i)
        t = self.targets[i]
        # Both images from one lighting evaluation: in gouraud shading OpenGL clamps
        # each vertex's colour before interpolating, so where a vertex saturates
        # clip(unclamped) is not the image.
        clamped, colour = jp.shade_scene_both(scene, surface)
        return _residual(clamped[..., :3], colour[..., :3], t.colour, t.weight)

    def residuals_natural(self, values) -> jax.Array:
        """The images' residuals (n_pixels * 3,) at `values` (scene units)."""
        return jnp.concatenate([self.target_residual(values, i).ravel() for i in range(len(self.targets))])

    def residuals(self, u, args=None) -> jax.Array:
        """The solver's residual at its vector `u`: the images', and a smoothness prior's
        on the maps where `arrays` has one."""
        return _residuals(self, u)

    @property
    def n_pixels(self) -> int:
        """Fitted pixels over all targets (without the padding)."""
        return sum(int(t.count) for t in self.targets)

    @property
    def n_residuals(self) -> int:
        """Residual channels (RGB of each fitted pixel), at least 1: the RMSE's denominator."""
        return max(self.n_pixels * 3, 1)


def _set(scene: jp.Scene, p, v, index: int | None) -> jp.Scene:
    """`scene` with parameter `p` (not vertex colours) set to `v`, where it applies to
    target `index`."""
    if p.field == "diffuse_map":
        return set_map(scene, p.row, jnp.asarray(v, get_map(scene, p.row).texels.dtype))
    if p.target is None or p.target == index:
        return p.set(scene, v)
    return scene


@jax.jit
def _residuals(problem: Problem, u: jax.Array) -> jax.Array:
    # A jit inside the solver's programs: the solver evaluates the residual (and its
    # derivatives) several times a step, and JAX traces a jitted function once per input
    # shape, so each later use reuses that trace (less tracing in a new process).
    values = problem.natural(u)
    r = problem.residuals_natural(values)
    if problem.arrays is None or not problem.arrays.smoothness:
        return r
    return jnp.concatenate([r] + problem.arrays.prior(problem.params, values, r.dtype))


def _loss(problem, u):
    return kept_call("fit-loss", lambda problem, u: (jnp.sum(problem.residuals(u) ** 2),), problem, u)[0]


def _initial(problem):
    return kept_call("fit-initial", lambda problem: (problem.initial(),), problem)[0]


def _natural(problem, u):
    return list(kept_call("fit-natural", lambda problem, u: tuple(problem.natural(u)), problem, u))


def _named(problem, values) -> dict:
    """Values by name: lists, but maps and vertex colours as float64 arrays (a list of a
    512x512 map's texels would take longer to make than a step)."""
    return {p.name: np.asarray(v, np.float64) if is_array(p) else np.asarray(v, np.float64).tolist()
            for p, v in zip(problem.params, values)}
