"""Hertz elastic repulsion."""
from jaxdem.contact._safe import safe_pow, safe_sqrt


def normal_force_hertz(overlap, r_eff, E_eff):
    """F_n = 4/3 E* sqrt(R*) delta^(3/2) [N], positive = repulsive; 0 for delta <= 0."""
    return 4.0 / 3.0 * E_eff * safe_sqrt(r_eff) * safe_pow(overlap, 1.5)


def contact_radius_hertz(overlap, r_eff):
    """a = sqrt(R* delta) [m]."""
    return safe_sqrt(r_eff * overlap)
