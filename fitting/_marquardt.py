"""Levenberg-Marquardt with Marquardt's scaling: the damping of each unknown in
proportion to its own Jacobian column, (J^T J + lambda diag(J^T J)) step = -J^T r.

optimistix's `LevenbergMarquardt` damps every unknown alike, (J^T J + lambda I): an
unknown whose column is small against the rest (the specular colour of a material
whose highlight is barely seen, or one nearing its bound at 0, where softplus flattens
its column in proportion to the value) moves by |column|^2 / lambda a step while the
strong columns set lambda. Freeing every material of the Cornell box showed it: the
walls' specular colours, true value 0, crept from 0.02 to 0.018 in 100 steps while the
loss fell by thousands of times the noise level, never converging. Scaled, each unknown
takes its Gauss-Newton step damped by the same factor 1 / (1 + lambda) whatever its
column's size, and a value heading for its bound gets there geometrically.

`fitting.make_solver` uses it for "lm" when the free values belong to several materials;
on a few comparable unknowns optimistix's own takes fewer steps (`benchmarks.suite`'s
stress cases: 8 against 11 on the baseline, 12 against 21 from a guess 10x too large).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

# The scale of a column is its norm, but at least this fraction of the strongest one's.
# Scaled to a column that vanishes (a highlight sharpened until no pixel shows it, a
# specular colour far along its way to 0), a step would be as large as the linear model
# of a value the images no longer see asks: on the Cornell box, unfloored, such specular
# colours wandered to 6741 and rejected steps stalled the fit; at 1e-3 every value stays
# in its plausible range (a step there is damped as Levenberg's, which it then is), and
# a specular colour heading for 0 still reaches where its pixels lie within the noise.
COLUMN_FLOOR = 1e-3


class _State(eqx.Module):
    f_info: optx.FunctionInfo.ResidualJac
    scale: jax.Array  # (p,) the columns' norms, floored (COLUMN_FLOOR)


class MarquardtDescent(optx.AbstractDescent):
    """The damped Gauss-Newton step with Marquardt's column scaling, for a flat `y` (p,)
    and a flat residual (N,): solves [J D^-1; sqrt(lambda) I] z = [-r; 0] for z = D step,
    D = diag(column norms of J), lambda = 1 / step_size (the trust-region search's)."""

    linear_solver: lx.AbstractLinearSolver

    def init(self, y, f_info_struct):
        zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype) if isinstance(x, jax.ShapeDtypeStruct) else x,
                             f_info_struct)
        return _State(zeros, jnp.zeros(y.shape, y.dtype))

    def query(self, y, f_info, state):
        column = jnp.linalg.norm(f_info.jac.as_matrix(), axis=0)
        # Not below COLUMN_FLOOR of the strongest column (a zero column included: its
        # step is 0 anyway).
        return _State(f_info, jnp.maximum(column, COLUMN_FLOOR * jnp.max(column)))

    def step(self, step_size, state):
        eps = jnp.finfo(step_size.dtype).eps
        lm = jnp.where(step_size > eps, 1 / jnp.where(step_size > eps, step_size, 1), jnp.finfo(step_size.dtype).max)
        # All zero (no residual depends on anything): nothing to scale, and no step.
        scale = jnp.where(state.scale > 0, state.scale, 1.0)
        jac = state.f_info.jac.as_matrix() / scale
        p = jac.shape[1]
        matrix = jnp.concatenate([jac, jnp.sqrt(lm) * jnp.eye(p, dtype=jac.dtype)])
        vector = jnp.concatenate([jnp.ravel(state.f_info.residual), jnp.zeros(p, jac.dtype)])
        sol = lx.linear_solve(lx.MatrixLinearOperator(matrix), vector, self.linear_solver, throw=False)
        return -sol.value / scale, optx.RESULTS.promote(sol.result)


class ScaledLevenbergMarquardt(optx.AbstractGaussNewton):
    """`optimistix.LevenbergMarquardt` with `MarquardtDescent` (same trust-region search,
    termination and norm)."""

    rtol: float
    atol: float
    norm: object
    descent: MarquardtDescent
    search: optx.ClassicalTrustRegion
    verbose: object

    def __init__(self, rtol: float, atol: float, linear_solver: lx.AbstractLinearSolver, norm=optx.max_norm):
        self.rtol, self.atol, self.norm = rtol, atol, norm
        self.descent = MarquardtDescent(linear_solver)
        self.search = optx.ClassicalTrustRegion()
        self.verbose = lambda **kwargs: None  # as optimistix's verbose=False
