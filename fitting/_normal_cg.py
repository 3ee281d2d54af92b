"""The linear solver of a map or vertex-colour fit's Gauss-Newton steps: conjugate
gradients on the normal equations, matrix-free (`NormalCG`). Imported only where a
solver is built (`fitting._solvers.Solver.build`, inside a traced program): a process
whose programs are kept never needs lineax."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import lineax as lx

# The conjugate-gradient solve of each Gauss-Newton step, inexact on purpose (an inexact
# Newton method: the next step linearises again). It stops at the first of:
# - converged: every component i of the normal equations' residual within
#   CG_ATOL + CG_RTOL |b_i| (b = J^T F; b_i is 0 for a texel no pixel sees, so CG_ATOL must
#   be > 0), and the last update within CG_ATOL + CG_RTOL |x_i|. Measured on spot, four
#   160x160 views, a 64x64 map from grey: rtol 1e-3, atol 1e-6 converged in 8 steps in
#   2.3 s, the first two steps ~1.3 s each; rtol 0.1, atol 1e-5 in 14 steps in 0.35-0.9 s,
#   to the same texel errors (median 3e-8 or better). Without the update test, vertex
#   colours from two 48x48 views stopped at 7 steps with a sum of squares 6x larger;
# - stalled: an iteration that lowers the step's sum of squares by less than CG_PROGRESS
#   of what the linear model has left (or a model with nothing left that float arithmetic
#   can show). What is left then lies along directions the images barely see (texels one
#   pixel samples at a grazing angle, their values near a bound of the transform), where
#   iterations gain almost nothing: a 256x256 map from four 256x256 views, whose solves
#   ran to CG_MAX_STEPS from the seventh step without this rule (14 steps in 84.6 s),
#   converges in 18 steps in 2.0-2.3 s (median texel error 1.2e-7);
# - CG_MAX_STEPS iterations.
CG_RTOL = 0.1
CG_ATOL = 1e-5
CG_PROGRESS = 1e-3
CG_MAX_STEPS = 2000


def _dot(a, b):
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


class NormalCG(lx.AbstractLinearSolver):
    """Least squares min |A x - b| by conjugate gradients on A^T A x = A^T b, in the
    unknowns' space whatever A's shape, stopped as an inexact Newton step is (see
    CG_PROGRESS): converged, or stalled along directions the images barely see.

    Not `lineax.Normal(lineax.CG)`, measured on a 256x256 map (196,608 unknowns) from four
    views:
    - where there are fewer residuals than unknowns (many texels unseen) `Normal` solves
      A A^T z = b in the residuals' space: singular, as most of A's columns are zero, and
      CG did not converge in 2,000 iterations;
    - lineax's CG has no rule for a stall: along the barely-seen directions each
      iteration gains almost nothing while its updates stay large, and each solve from the
      seventh step ran to its limit (14 steps in 84.6 s, against 2.0-2.3 s here);
    - its breakdown test (p^T A p <= 100 eps n r^T z) took an ordinary first step at
      n = 196,608 for a breakdown and returned NaN; here a p^T A p <= 0 ends the solve
      (p then lies in A's null space: nothing the images see is left to solve for);
    - truncated at its step limit, the iterate is taken (a descent step) rather than
      failing the fit: the loop judges the point it reaches and keeps the best.

    The unknowns come scaled to a unit diagonal of A^T A (`fitting._mapfit.with_scale`), so no
    preconditioner is applied."""

    def init(self, operator, options):
        return operator

    def compute(self, state, vector, options):
        operator = state
        b = operator.T.mv(vector)
        tolerance = lambda t: jax.tree.map(lambda v: CG_ATOL + CG_RTOL * jnp.abs(v), t)  # per component
        scale = tolerance(b)
        bb = _dot(b, b)
        ff = _dot(vector, vector)  # twice the model's value at 0

        def over(a, scale):  # whether some |a_i| > scale_i
            return functools.reduce(jnp.maximum, [jnp.max(jnp.abs(x) / s) for x, s in
                                                  zip(jax.tree.leaves(a), jax.tree.leaves(scale))]) > 1

        def unconverged(r, x, step):
            moving = over(step, tolerance(x))
            return over(r, scale) | moving

        def cond(carry):
            x, r, _, _, k, done, gain, gained, step = carry
            left = ff - gained  # twice the model's value now
            slow = (k >= 1) & ((gain < CG_PROGRESS * left) | (left <= 0))
            return ~done & (k < CG_MAX_STEPS) & ~slow & unconverged(r, x, step)

        def body(carry):
            x, r, p, rr, k, _, _, gained, _ = carry
            ap = operator.T.mv(operator.mv(p))
            pap = _dot(p, ap)
            ok = pap > 0
            alpha = jnp.where(ok, rr / jnp.where(ok, pap, 1.0), 0.0)
            step = jax.tree.map(lambda p: alpha * p, p)
            x = jax.tree.map(lambda x, s: x + s, x, step)
            r = jax.tree.map(lambda r, ap: r - alpha * ap, r, ap)
            rr_next = _dot(r, r)
            p = jax.tree.map(lambda r, p: r + (rr_next / rr) * p, r, p)
            gain = alpha * rr  # twice what this iteration lowered the model by
            return x, r, p, rr_next, k + 1, ~ok, gain, gained + gain, step

        zero = jnp.zeros((), bb.dtype)
        x0 = jax.tree.map(jnp.zeros_like, b)
        inf = jax.tree.map(lambda v: jnp.full_like(v, jnp.inf), b)
        x, *_, k, _, _, _, _ = jax.lax.while_loop(cond, body, (x0, b, b, bb, 0, bb <= 0, zero, zero, inf))
        return x, lx.RESULTS.successful, {"num_steps": k, "max_steps": CG_MAX_STEPS}

    def transpose(self, state, options):
        raise NotImplementedError("NormalCG: a fit's linear solves are not differentiated")

    def conj(self, state, options):
        raise NotImplementedError("NormalCG: a fit's linear solves are not differentiated")

    def assume_full_rank(self):
        return False
