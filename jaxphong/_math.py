"""Small numerically guarded helpers: no NaN or inf in values or gradients."""

import jax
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


def _rescaled(v: Float[Array, "... 3"]):
    """(v * k, |v * k|^2) with k the exact power of two that puts v's largest component
    in [1, 2) (read off its exponent bits; the zero vector stays zero). k carries no
    gradient, and the gradient's intermediates stay in range too (|v * k|^2 is in [1, 12)).
    """
    m = jax.lax.stop_gradient(jnp.maximum(jnp.maximum(jnp.abs(v[..., 0]), jnp.abs(v[..., 1])),
                                          jnp.abs(v[..., 2])))
    info = jnp.finfo(v.dtype)
    itype = jnp.dtype(f"int{info.bits}")
    top = (1 << info.nexp) - 2  # the exponent field of 2^bias: k's is top - m's, clipped to normal
    field = (jax.lax.bitcast_convert_type(m, itype) >> info.nmant) & (top + 1)
    k = jax.lax.bitcast_convert_type(jnp.clip(top - field, 1, top).astype(itype) << info.nmant, v.dtype)
    w = v * k[..., None]
    return w, dot3(w, w)


def safe_norm(v: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Euclidean length over the last axis, with a finite gradient at zero (where it is 0)."""
    sq = dot3(v, v)
    ok = sq > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _unit(v, sq):
    sq = sq[..., None]
    ok = sq > 0
    # sqrt(1 / x), not 1 / sqrt(x): XLA rewrites the latter to rsqrt, which its CPU
    # backend evaluates at ~3.6 ns an element against ~1.0 (measured, jaxlib 0.10.2).
    return v * jnp.where(ok, jnp.sqrt(1.0 / jnp.where(ok, sq, 1.0)), 0.0)


def safe_normalize(v: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Unit vector along `v`; a vector whose squared length underflows to zero (float32:
    components below ~1e-19) maps to the zero vector, and so does one whose squared length
    overflows (above ~1.8e19). For per-pixel vectors of a scene within its documented
    coordinate range (points, normals, half vectors); `normalize` takes any vector.

    The mask is per vector, so one zero row cannot leak NaN into the others, and the
    double `where` keeps the gradient at the zero vector finite (it is zero there).
    """
    return _unit(v, dot3(v, v))


def normalize(v: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Unit vector along any nonzero `v`, however short or long, as OpenGL normalises
    (a light direction of 1e-20 in every component is a direction); zero for the zero
    vector, with a zero gradient there. Components below the smallest normal float
    count as zero (XLA's CPU backend flushes denormals).

    `v` is first scaled by an exact power of two (`_rescaled`): where `safe_normalize`
    neither under- nor overflows the two agree to the last bit but for about one
    element in 10^6 (1 ulp). It costs ~25% more than `safe_normalize` alone, and more
    inside large fusions: use it for per-light and per-camera vectors and per-vertex
    normals, `safe_normalize` per pixel.
    """
    return _unit(*_rescaled(v))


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
