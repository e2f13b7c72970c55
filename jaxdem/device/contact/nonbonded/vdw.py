"""Non-bonded van der Waals attraction (Hamaker; paper Eqs. 8-9, after Parteli et al. 2014).

Registered as the non-bonded law "vdw"; it acts up to D_max beyond touching.
"""
import jax.numpy as jnp

from jaxdem.device.contact.registry import NonBondedLaw, register


def hamaker_constant(gamma, d_min):
    """A_H = 24 pi D_min^2 gamma [J] (paper Eq. 9)."""
    return 24.0 * jnp.pi * d_min**2 * gamma


def force_vdw(overlap, r_eff, gamma, d_min, d_max):
    """Magnitude of the attraction [N] (>= 0, acts to pull the surfaces together), Eq. 8:

    A_H R* / (6 D_min^2)              if delta >= 0
    A_H R* / (6 (delta - D_min)^2)    if -D_max <= delta < 0
    0                                 otherwise.
    """
    A = hamaker_constant(gamma, d_min)
    gap = jnp.maximum(d_min - overlap, d_min)  # = D_min for delta >= 0
    in_range = overlap >= -d_max
    return jnp.where(in_range, A * r_eff / (6.0 * gap**2), 0.0)


def energy_vdw(overlap, r_eff, gamma, d_min, d_max):
    """Potential energy of Eq. 8 [J], zero for delta < -D_max, continuous everywhere.

    For -D_max <= delta < 0:  U = -(A R*/6) (1/(D_min - delta) - 1/(D_min + D_max));
    for delta >= 0 it continues linearly with slope -A R*/(6 D_min^2)
    (so that dU/d delta = -F_vdW; F_rep = dU/d delta, repulsion positive).
    """
    A = hamaker_constant(gamma, d_min)
    k = A * r_eff / 6.0
    d = jnp.maximum(overlap, -d_max)
    u_sep = -k * (1.0 / (d_min - jnp.minimum(d, 0.0)) - 1.0 / (d_min + d_max))
    u = u_sep - k / d_min**2 * jnp.maximum(d, 0.0)
    return jnp.where(overlap >= -d_max, u, 0.0)


VDW = register(NonBondedLaw(
    name="vdw",
    attraction=lambda d, p: force_vdw(d, p.r_eff, p.gamma, p.d_min, p.d_max),
    energy=lambda d, p: energy_vdw(d, p.r_eff, p.gamma, p.d_min, p.d_max),
    reach=lambda d_max: float(d_max),
    doc="van der Waals (paper Eqs. 8-9): A_H R* / (6 D^2), D >= D_min, up to D_max"))
