"""JKR adhesive elastic contact (Johnson, Kendall & Roberts 1971; paper Eq. 6).

The overlap and the contact radius a are related by

    delta = a^2 / R* - 2 sqrt(pi gamma a / E*)                              (1)

and the elastic-adhesive normal force (positive = repulsive) is

    F_JKR = 4 E* a^3 / (3 R*) - 4 sqrt(pi gamma E* a^3).                    (2)

Following the paper the contact exists only while delta > 0 and breaks at
delta = 0, so the largest attraction reached is F_JKR(0) = -(8/9) 3 pi gamma R*.

Contact radius in closed form. With x = sqrt(a), (1) is the depressed quartic
x^4 + p x + q = 0, p = -2 R* c, q = -R* delta, c = sqrt(pi gamma / E*).
Ferrari's resolvent m^3 + P m + Q = 0 (P = R* delta, Q = -(R* c)^2 / 2) has one
positive root for delta >= 0, written without cancellation as
m = -Q / (u^2 + u v + v^2), u = cbrt(-Q/2 + sqrt(Q^2/4 + P^3/27)), v = P / (3u).
With D = u^2 + uv + v^2 the larger (stable) root is
x = (s + sqrt(4 sqrt(D) - s^2)) / 2, s = R* c / sqrt(D), and a = x^2.
This is exact, branch-free for delta >= 0 and differentiable; at gamma = 0 it
reduces to Hertz, a = sqrt(R* delta).

Energy, exact in a (delta > 0): U_JKR = G(a) - G(a0) with
G(a) = 8 E* a^5 / (15 R*^2) - (8/3) c E* a^(7/2) / R* + 2 pi gamma a^2
(dG/da = F_JKR(a) d delta/da, so dU/d delta = F_JKR). Registered as the normal law "jkr".
"""
import jax.numpy as jnp

from jaxdem.device.contact._safe import safe_pow, safe_sqrt
from jaxdem.device.contact.registry import NormalLaw, register


def adhesion_parameter(gamma, E_eff):
    """c = sqrt(pi gamma / E*) [m^(1/2)]."""
    return safe_sqrt(jnp.pi * gamma / E_eff)


def contact_radius_jkr(overlap, r_eff, E_eff, gamma):
    """JKR contact radius a(delta) [m] on the stable branch, for delta >= 0 (clamped).

    At delta = 0: a0 = (4 pi gamma R*^2 / E*)^(1/3).
    """
    c = adhesion_parameter(gamma, E_eff)
    P = r_eff * jnp.maximum(overlap, 0.0)
    half_neg_Q = 0.25 * (r_eff * c) ** 2  # -Q/2
    arg = half_neg_Q + safe_sqrt(half_neg_Q**2 + P**3 / 27.0)
    u = jnp.where(arg > 0, jnp.cbrt(jnp.where(arg > 0, arg, 1.0)), 0.0)
    u_safe = jnp.where(u > 0, u, 1.0)
    v = jnp.where(u > 0, P / (3.0 * u_safe), 0.0)
    D = u**2 + u * v + v**2
    D_safe = jnp.where(D > 0, D, 1.0)
    s = jnp.where(D > 0, r_eff * c / jnp.sqrt(D_safe), 0.0)
    x = 0.5 * (s + safe_sqrt(4.0 * safe_sqrt(D) - s**2))
    return x**2


def overlap_from_contact_radius_jkr(a, r_eff, E_eff, gamma):
    """delta(a) = a^2 / R* - 2 sqrt(pi gamma a / E*) [m] (Eq. 1 above)."""
    return a**2 / r_eff - 2.0 * adhesion_parameter(gamma, E_eff) * safe_sqrt(a)


def normal_force_jkr_from_radius(a, r_eff, E_eff, gamma):
    """F_JKR(a) = 4 E* a^3 / (3 R*) - 4 sqrt(pi gamma E* a^3) [N] (paper Eq. 6, no damping)."""
    c = adhesion_parameter(gamma, E_eff)
    return 4.0 * E_eff * a**3 / (3.0 * r_eff) - 4.0 * c * E_eff * safe_pow(a, 1.5)


def normal_force_jkr(overlap, r_eff, E_eff, gamma):
    """JKR normal force [N], positive = repulsive, zero where delta <= 0 (contact broken)."""
    a = contact_radius_jkr(overlap, r_eff, E_eff, gamma)
    return jnp.where(overlap > 0, normal_force_jkr_from_radius(a, r_eff, E_eff, gamma), 0.0)


def pull_off_force_jkr(gamma, r_eff):
    """Classic JKR pull-off force F_c = 3 pi gamma R* [N] (w = 2 gamma; Thornton 1991).

    It enters the Coulomb limit of the tangential force (|F_JKR + 2 F_c|). With the contact
    breaking at delta = 0 the largest attraction actually reached is (8/9) F_c.
    """
    return 3.0 * jnp.pi * gamma * r_eff


def _G(a, r_eff, E_eff, gamma):
    c = adhesion_parameter(gamma, E_eff)
    return (8 * E_eff * a**5 / (15 * r_eff**2) - 8.0 / 3.0 * c * E_eff * a**3.5 / r_eff
            + 2 * jnp.pi * gamma * a**2)


def energy_jkr(overlap, r_eff, E_eff, gamma):
    """U_ER + U_SA [J] of the paper's JKR, G(a) - G(a0) (0 for delta <= 0), exact."""
    a = contact_radius_jkr(overlap, r_eff, E_eff, gamma)
    a0 = (4 * jnp.pi * gamma * r_eff**2 / E_eff) ** (1.0 / 3.0)
    return jnp.where(overlap > 0, _G(a, r_eff, E_eff, gamma) - _G(a0, r_eff, E_eff, gamma), 0.0)


def _elastic(overlap, p):
    a = contact_radius_jkr(overlap, p.r_eff, p.E_eff, p.gamma)
    return normal_force_jkr_from_radius(a, p.r_eff, p.E_eff, p.gamma), a


JKR = register(NormalLaw(
    name="jkr", adhesive=True, elastic=_elastic,
    pull_off=lambda p: pull_off_force_jkr(p.gamma, p.r_eff),
    energy=lambda d, p: energy_jkr(d, p.r_eff, p.E_eff, p.gamma),
    doc="JKR (paper Eq. 6): adhesive elastic contact, breaks at delta = 0"))
