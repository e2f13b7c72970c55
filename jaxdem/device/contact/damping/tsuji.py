"""Viscous damping from the coefficient of restitution (Tsuji et al. 1992), as LIGGGHTS
uses it with Hertz:

    beta  = ln e / sqrt(ln^2 e + pi^2)
    eta   = -2 sqrt(5/6) beta sqrt(S m*)          [kg/s]

with S_n = 2 E* sqrt(R* delta) in the normal and S_t = 8 G* sqrt(R* delta) in the
tangential direction. With Hertz this gives a coefficient of restitution equal to
e at any impact speed.
"""
import jax.numpy as jnp

from jaxdem.device.contact._safe import safe_sqrt


def damping_ratio(restitution):
    """beta = ln e / sqrt(ln^2 e + pi^2) (<= 0; 0 for e = 1)."""
    ln_e = jnp.log(restitution)
    return ln_e / jnp.sqrt(ln_e**2 + jnp.pi**2)


def damping_coefficient(restitution, stiffness, m_eff):
    """eta = -2 sqrt(5/6) beta sqrt(S m*) [kg/s] for a contact stiffness S [N/m]."""
    return -2.0 * jnp.sqrt(5.0 / 6.0) * damping_ratio(restitution) * safe_sqrt(stiffness * m_eff)


def normal_stiffness(contact_radius_or_overlap_root, E_eff):
    """S_n = 2 E* a_s [N/m] where a_s = sqrt(R* delta) (default) or the JKR contact radius."""
    return 2.0 * E_eff * contact_radius_or_overlap_root


def tangential_stiffness(contact_radius_or_overlap_root, G_eff):
    """S_t = 8 G* a_s [N/m] where a_s = sqrt(R* delta)."""
    return 8.0 * G_eff * contact_radius_or_overlap_root
