"""Small numerically guarded helpers: no NaN or inf in values or gradients."""

import jax.numpy as jnp
from jaxtyping import Array, Float


def safe_norm(v: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Euclidean length over the last axis, with a finite gradient at zero (where it is 0)."""
    sq = jnp.sum(v * v, axis=-1)
    ok = sq > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def safe_normalize(v: Float[Array, "... 3"], eps: float = 1e-30) -> Float[Array, "... 3"]:
    """Unit vector along `v`; a zero (or denormal) vector maps to the zero vector.

    The mask is per vector, so one zero row cannot leak NaN into the others, and the
    double `where` keeps the gradient at the zero vector finite (it is zero there).
    """
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = sq > eps
    return v * jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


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
