"""The problem a fit solves: free parameters shared by several targets, their residual
over all of them, and the kept programs that map the solver's unconstrained vector to
scene units."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from ._kept import kept_call
from ._params import from_unconstrained, to_unconstrained
from ._target import _residual


class Problem(eqx.Module):
    """Free parameters shared by several targets. `params` is static structure."""

    targets: list
    params: tuple = eqx.field(static=True)

    def natural(self, u: jax.Array) -> list[jax.Array]:
        """Unconstrained vector -> per-parameter values in scene units."""
        out, start = [], 0
        for p in self.params:
            n = len(p.components)
            out.append(from_unconstrained(p, u[start:start + n]))
            start += n
        return out

    def scene_with(self, scene: jp.Scene, values: Sequence[jax.Array], index: int | None = None) -> jp.Scene:
        """`scene` with the free parameters set to `values` (scene units); a per-target
        parameter (an exposure) only in the scene of target `index`."""
        for p, v in zip(self.params, values):
            if p.target is None or p.target == index:
                scene = p.set(scene, v)
        return scene

    def residuals_natural(self, values) -> jax.Array:
        parts = []
        for i, t in enumerate(self.targets):
            scene = self.scene_with(t.scene, values, i)
            # Both images from one lighting evaluation: in gouraud shading OpenGL clamps
            # each vertex's colour before interpolating, so where a vertex saturates
            # clip(unclamped) is not the image.
            clamped, colour = jp.shade_scene_both(scene, t.surface)
            parts.append(_residual(clamped[..., :3], colour[..., :3], t.colour, t.weight).ravel())
        return jnp.concatenate(parts)

    def residuals(self, u, args=None) -> jax.Array:
        return _residuals(self, u)

    def initial(self) -> jax.Array:
        return jnp.concatenate([to_unconstrained(p, p.get(self.targets[0].scene)) for p in self.params])

    @property
    def n_pixels(self) -> int:
        """Fitted pixels over all targets (without the padding)."""
        return sum(int(t.count) for t in self.targets)

    @property
    def n_residuals(self) -> int:
        """Residual channels (RGB of each fitted pixel), at least 1: the RMSE's denominator."""
        return max(self.n_pixels * 3, 1)


@jax.jit
def _residuals(problem: Problem, u: jax.Array) -> jax.Array:
    # A jit inside the solver's programs: the solver evaluates the residual (and its
    # derivatives) several times a step, and JAX traces a jitted function once per input
    # shape, so each later use reuses that trace (less tracing in a new process).
    return problem.residuals_natural(problem.natural(u))


def _loss(problem, u):
    return kept_call("fit-loss", lambda problem, u: (jnp.sum(problem.residuals(u) ** 2),), problem, u)[0]


def _initial(problem):
    return kept_call("fit-initial", lambda problem: (problem.initial(),), problem)[0]


def _natural(problem, u):
    return list(kept_call("fit-natural", lambda problem, u: tuple(problem.natural(u)), problem, u))


def _named(problem, values) -> dict:
    return {p.name: np.asarray(v, np.float64).tolist() for p, v in zip(problem.params, values)}
