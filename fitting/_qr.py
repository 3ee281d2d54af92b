"""Blocked (TSQR) QR of a tall matrix, one implementation (`tsqr`) for the least-squares
solvers' linear solves (`fitting._tall_qr.TallQR`, a lineax solver, traced) and the
identifiability report's R factor (`_r_factor`, float64 on the host)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import numpy as np


class _Layout(eqx.Module):
    """How a flat solution vector maps onto the operator's input pytree, and how many rows
    the operator has (static: part of the solver state's structure)."""

    treedef: object = eqx.field(static=True)
    shapes: tuple = eqx.field(static=True)
    rows: int = eqx.field(static=True)

    def unravel(self, x):
        out, start = [], 0
        for shape in self.shapes:
            size = math.prod(shape)
            out.append(x[start:start + size].reshape(shape))
            start += size
        return jax.tree.unflatten(self.treedef, out)


# Rows per block: few enough that BLAS runs each block's QR on one thread.
BLOCK_ROWS = 1024


def blocked(m: int, n: int) -> bool:
    """Whether an m x n matrix is factorised in blocks (`tsqr`): at least two blocks of
    rows, each block at least 4n rows tall. Smaller ones take one QR."""
    return m >= 2 * BLOCK_ROWS and n <= BLOCK_ROWS // 4


def tsqr(xp, matrix):
    """The blocked QR of a tall (m, n) matrix: the QR of each block of `BLOCK_ROWS` rows,
    then the QR of their stacked R factors (a backward-stable factorisation, as one QR).

    Args:
        xp: the array library: `numpy` (on the host) or `jax.numpy` (traced).
        matrix: (m, n), `blocked(m, n)`.

    Returns:
        (a, taus, top, top_taus), LAPACK's Householder form (geqrf's): a (blocks, BLOCK_ROWS,
        n), per block R on and above the diagonal and the reflectors below, taus
        (blocks, n) their scales; top (blocks * n, n) and top_taus (n,) the same for the
        stack of the blocks' R factors. The R of the whole matrix is triu(top[:n]).
    """
    m, n = matrix.shape
    blocks = -(-m // BLOCK_ROWS)
    # Zero rows change neither the least-squares solution nor R.
    matrix = xp.pad(matrix, ((0, blocks * BLOCK_ROWS - m), (0, 0)))
    h, taus = xp.linalg.qr(matrix.reshape(blocks, BLOCK_ROWS, n), mode="raw")
    a = xp.swapaxes(h, -1, -2)  # ("raw" is the transpose of LAPACK's column-major result)
    top, top_taus = xp.linalg.qr(xp.triu(a[:, :n]).reshape(blocks * n, n), mode="raw")
    return a, taus, xp.swapaxes(top, -1, -2), top_taus


def _r_factor(a: np.ndarray) -> np.ndarray:
    """The p x p R of a QR of a tall N x p matrix, in float64: R^T R = a^T a, and a and R
    have the same singular values and right singular vectors.

    In blocks of rows (`tsqr`): for N ~ 50k, LAPACK's QR or SVD of the whole matrix runs
    its matrix-vector products over threads that, on busy cores, wait for each other
    (20-80 ms); the blocks take a few ms on any load.
    """
    a = np.asarray(a, np.float64)
    m, n = a.shape
    if not blocked(m, n):
        return np.linalg.qr(a, mode="r")
    return np.triu(tsqr(np, a)[2][:n])
