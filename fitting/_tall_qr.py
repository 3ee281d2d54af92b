"""`TallQR`: the least-squares solvers' linear solves, a lineax solver over the blocked QR
of `fitting._qr`. Imported only where a solver is built (`fitting._solvers.Solver.build`,
inside a traced program): a process whose programs are kept never needs lineax."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx

from ._qr import _Layout, blocked, tsqr


class TallQR(lx.AbstractLinearSolver):
    """Least squares for a tall operator by QR, as `lineax.QR`, in blocks of rows (TSQR).

    The least-squares solvers' linear systems are N x p with N residuals (~50k) and p free
    scalars (a few): one Householder QR of the whole matrix is a sequence of
    matrix-vector products over all N rows, which LAPACK's BLAS splits over threads,
    and on a machine whose cores are busy (its own XLA threads, other processes) those
    threads wait for each other: 30-60 ms a solve where one thread takes 1 ms. QR of
    blocks of `BLOCK_ROWS` rows (each small enough for BLAS to run on one thread), then QR
    of their stacked R factors, is the same factorisation (backward stable like one QR;
    the solution equal up to rounding) at 1-2 ms on any load. Operators with fewer than
    two blocks of rows go to `lineax.QR`.
    """

    def init(self, operator, options):
        matrix = operator.as_matrix()
        m, n = matrix.shape
        if not blocked(m, n):
            return None, lx.QR().init(operator, options)
        structure = jax.tree.leaves(operator.in_structure())
        layout = _Layout(jax.tree.structure(operator.in_structure()), tuple(x.shape for x in structure), m)
        return (*tsqr(jnp, matrix), layout), None

    def compute(self, state, vector, options):
        factors, fallback = state
        if factors is None:
            return lx.QR().compute(fallback, vector, options)
        a, taus, top, top_taus, layout = factors
        blocks, rows, n = a.shape
        # The operator's rows are its output leaves raveled in order (`as_matrix`).
        b = jnp.concatenate([jnp.ravel(x) for x in jax.tree.leaves(vector)])
        b = jnp.pad(b, (0, blocks * rows - layout.rows)).reshape(blocks, rows, 1)
        c = jax.lax.linalg.ormqr(a, taus, b, transpose=True)[:, :n, 0].reshape(blocks * n, 1)
        c = jax.lax.linalg.ormqr(top, top_taus, c, transpose=True)[:n, 0]
        x = jax.scipy.linalg.solve_triangular(top[:n], c, trans="N", unit_diagonal=False)
        return layout.unravel(x), lx.RESULTS.successful, {}

    def transpose(self, state, options):
        raise NotImplementedError("TallQR solves least-squares problems; it has no transpose")

    def conj(self, state, options):
        raise NotImplementedError("TallQR solves real least-squares problems")

    def assume_full_rank(self):
        return True
