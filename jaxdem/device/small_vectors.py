"""Dot products, norms and finiteness of short vectors (the last axis: 3 or 4 components),
written component by component.

On the CPU, XLA lowers a reduction over a last axis of length 3 (``jnp.sum(a * b, -1)``,
``jnp.linalg.norm``) to a separate library kernel that costs about as much as a whole shape
function evaluation per pair (measured 0.13 ms per reduction over 6620 pairs); written out,
the sum fuses with its neighbours into elementwise work. The same values to round-off, the same
gradients. Each use was kept where an interleaved A/B of the step showed it faster (the tangential
spring's norms and projection: spheres 0.935x, cubes 0.945x the time; benchmarks/ab_engines.py).
"""
import jax.numpy as jnp


def dot(a, b):
    """sum_k a_k b_k over the last axis (static length)."""
    out = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * b[..., k]
    return out


def norm(a):
    """|a| over the last axis (gradient undefined at 0, like ``jnp.linalg.norm``)."""
    return jnp.sqrt(dot(a, a))


def all_finite(a):
    """True where every component along the last axis is finite."""
    out = jnp.isfinite(a[..., 0])
    for k in range(1, a.shape[-1]):
        out = out & jnp.isfinite(a[..., k])
    return out
