"""Small numerically guarded helpers: no NaN or inf in values or gradients."""

import jax.numpy as jnp
from jaxtyping import Array, Float


def dot3(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Dot product over a last axis of length 3, written out.

    Not `jnp.dot` / `jnp.sum`: XLA's CPU backend turns a batched contraction of length 3
    into a library call (a "ynn fusion") that costs ~10x the three multiplies; written
    out, it fuses with its neighbours (shading a 512x512 phong image: 16 ms -> 3 ms).
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def weighted3(w: Float[Array, "... 3"], x: Float[Array, "... 3 C"]) -> Float[Array, "... C"]:
    """sum_k w[..., k] * x[..., k, :]: barycentric interpolation, written out (see `dot3`)."""
    return w[..., 0:1] * x[..., 0, :] + w[..., 1:2] * x[..., 1, :] + w[..., 2:3] * x[..., 2, :]


def safe_norm(v: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Euclidean length over the last axis, with a finite gradient at zero (where it is 0)."""
    sq = dot3(v, v)
    ok = sq > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def safe_normalize(v: Float[Array, "... 3"], eps: float = 1e-30) -> Float[Array, "... 3"]:
    """Unit vector along `v`; a zero (or denormal) vector maps to the zero vector.

    The mask is per vector, so one zero row cannot leak NaN into the others, and the
    double `where` keeps the gradient at the zero vector finite (it is zero there).
    """
    sq = dot3(v, v)[..., None]
    ok = sq > eps
    # sqrt(1 / x), not 1 / sqrt(x): XLA rewrites the latter to rsqrt, which its CPU
    # backend evaluates at ~3.6 ns an element against ~1.0 (measured, jaxlib 0.10.2).
    return v * jnp.where(ok, jnp.sqrt(1.0 / jnp.where(ok, sq, 1.0)), 0.0)


def gl_pow(base: Float[Array, "..."], exponent: Float[Array, "..."]) -> Float[Array, "..."]:
    """`max(base, 0) ** exponent` with OpenGL's rule that x^0 = 1, even for x <= 0.

    Derivatives: with respect to `base`, exponent * base^(exponent-1) for base > 0, and 0
    for base <= 0 (one-sided at 0 from the flat side); with respect to `exponent`,
    log(base) * base^exponent for base > 0, and 0 for base <= 0.
    """
    pos = base > 0
    safe_base = jnp.where(pos, base, 1.0)
    value = jnp.exp(exponent * jnp.log(safe_base))
    return jnp.where(pos, value, jnp.where(exponent == 0, 1.0, 0.0))
