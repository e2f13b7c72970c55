"""Superquadric f(X) = (|X/a|^n2 + |Y/b|^n2)^(n1/n2) + |Z/c|^n1 - 1 (paper Eq. 4).

Volume in closed form (Jaklic, Leonardis & Solina 2000) with eps1 = 2/n1, eps2 = 2/n2:
    V = 2 a b c eps1 eps2 B(eps1/2 + 1, eps1) B(eps2/2, eps2/2).
"""
import jax.numpy as jnp
from jax.scipy.special import gammaln


def _beta(x, y):
    return jnp.exp(gammaln(x) + gammaln(y) - gammaln(x + y))


def superquadric_volume(a, b, c, n1, n2):
    """V [m^3] of the superquadric with half-axes a, b, c [m] and blockiness n1, n2."""
    e1, e2 = 2.0 / n1, 2.0 / n2
    return 2.0 * a * b * c * e1 * e2 * _beta(e1 / 2.0 + 1.0, e1) * _beta(e2 / 2.0, e2 / 2.0)


def volume_equivalent_radius(a, b, c, n1, n2):
    """r with 4/3 pi r^3 = V [m] (1.82 um for the paper's cube: a = b = c = 1.5 um, n = 8)."""
    return (3.0 * superquadric_volume(a, b, c, n1, n2) / (4.0 * jnp.pi)) ** (1.0 / 3.0)


def bounding_radius(a, b, c, n1, n2):
    """Radius of the smallest centred sphere enclosing the superquadric [m], for a = b = c
    (the corner direction): r_b = a (2^(n1/n2) ... ) evaluated along the diagonal."""
    # along the body diagonal X = Y = Z = t a: (2 t^n2)^(n1/n2) + t^n1 = 1
    t = (2.0 ** (n1 / n2) + 1.0) ** (-1.0 / n1)
    return jnp.sqrt(3.0) * t * a
