"""Differentiable guards: where() that keeps gradients finite on the masked branch."""
import jax.numpy as jnp


def safe_sqrt(x):
    """sqrt(max(x, 0)) with a zero (not NaN/inf) gradient at and below 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def safe_pow(x, p):
    """max(x, 0)**p with a zero gradient at and below 0 (p > 0)."""
    pos = x > 0
    return jnp.where(pos, jnp.where(pos, x, 1.0) ** p, 0.0)
