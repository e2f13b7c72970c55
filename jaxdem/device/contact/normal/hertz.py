"""Hertz elastic repulsion, no adhesion (registered as the normal law "hertz")."""
import jax.numpy as jnp

from jaxdem.device.contact._safe import safe_pow, safe_sqrt
from jaxdem.device.contact.registry import NormalLaw, register


def normal_force_hertz(overlap, r_eff, E_eff):
    """F_n = 4/3 E* sqrt(R*) delta^(3/2) [N], positive = repulsive; 0 for delta <= 0."""
    return 4.0 / 3.0 * E_eff * safe_sqrt(r_eff) * safe_pow(overlap, 1.5)


def contact_radius_hertz(overlap, r_eff):
    """a = sqrt(R* delta) [m]."""
    return safe_sqrt(r_eff * overlap)


def energy_hertz(overlap, r_eff, E_eff):
    """U = 8/15 E* sqrt(R*) delta^(5/2) [J] (dU/d delta = F_Hertz); 0 for delta <= 0."""
    return 8.0 / 15.0 * E_eff * safe_sqrt(r_eff) * safe_pow(overlap, 2.5)


HERTZ = register(NormalLaw(
    name="hertz", adhesive=False,
    elastic=lambda d, p: (normal_force_hertz(d, p.r_eff, p.E_eff), contact_radius_hertz(d, p.r_eff)),
    pull_off=lambda p: jnp.zeros_like(p.r_eff),
    energy=lambda d, p: energy_hertz(d, p.r_eff, p.E_eff),
    doc="Hertz: F = 4/3 E* sqrt(R*) delta^3/2, no adhesion"))
