"""Material properties and the reduced (effective) pair quantities.

Conventions (docs/physics.md; they reproduce the paper's Table 3):

* R* = r_i r_j / (r_i + r_j); against a plate R* = r_i (plate radius -> inf).
* E* = 1 / ((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j)                      [Pa]
* G* = 1 / (2(2 - nu_i)(1 + nu_i)/E_i + 2(2 - nu_j)(1 + nu_j)/E_j)    [Pa]
* m* = m_i m_j / (m_i + m_j); against a plate m* = m_i.
* gamma is the surface energy density of ONE surface [J/m^2]; w = 2 gamma.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass


@pytree_dataclass
class Material:
    """Properties of one material; every field may be a JAX scalar (differentiable).

    density [kg/m^3], youngs_modulus E [Pa], poisson_ratio nu [-],
    friction mu_s [-] (sliding), restitution e in (0, 1] [-],
    surface_energy gamma [J/m^2] (one surface), d_min, d_max [m]
    (van der Waals cut-offs, paper Eqs. 8-9), rolling_friction mu_r [-] (the rolling
    resistance's torque mu_r R* F_N, when the force model has a rolling law).
    """

    density: float = 2730.0
    youngs_modulus: float = 5.0e6
    poisson_ratio: float = 0.3
    friction: float = 0.5
    restitution: float = 0.3
    surface_energy: float = 0.0
    d_min: float = 1.65e-10
    d_max: float = 1.0e-6
    rolling_friction: float = 0.0


#: The paper's Table 1 (Washino et al. 2025), with gamma = 0 (set it per study).
PAPER_MATERIAL = Material()

#: The paper's cube: a = b = c = 1.5 um, n1 = n2 = 8; its volume-equivalent radius.
PAPER_CUBE_HALF_EDGE = 1.5e-6


def effective_radius(r_i, r_j):
    """R* = r_i r_j / (r_i + r_j) [m]; pass r_j = jnp.inf for a plate (R* = r_i)."""
    r_j = jnp.asarray(r_j)
    return jnp.where(jnp.isinf(r_j), r_i, r_i * r_j / (r_i + jnp.where(jnp.isinf(r_j), 1.0, r_j)))


def effective_mass(m_i, m_j):
    """m* = m_i m_j / (m_i + m_j) [kg]; pass m_j = jnp.inf for a plate (m* = m_i)."""
    m_j = jnp.asarray(m_j)
    return jnp.where(jnp.isinf(m_j), m_i, m_i * m_j / (m_i + jnp.where(jnp.isinf(m_j), 1.0, m_j)))


def effective_youngs_modulus(E_i, nu_i, E_j, nu_j):
    """E* = 1 / ((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j) [Pa]."""
    return 1.0 / ((1.0 - nu_i**2) / E_i + (1.0 - nu_j**2) / E_j)


def effective_shear_modulus(E_i, nu_i, E_j, nu_j):
    """G* = 1 / (2(2 - nu_i)(1 + nu_i)/E_i + 2(2 - nu_j)(1 + nu_j)/E_j) [Pa]."""
    return 1.0 / (2.0 * (2.0 - nu_i) * (1.0 + nu_i) / E_i + 2.0 * (2.0 - nu_j) * (1.0 + nu_j) / E_j)


def sphere_volume(r):
    """V = 4/3 pi r^3 [m^3]."""
    return 4.0 / 3.0 * jnp.pi * r**3


def sphere_mass(r, density):
    """m = rho 4/3 pi r^3 [kg]."""
    return density * sphere_volume(r)


def sphere_moment_of_inertia(r, mass):
    """I = 2/5 m r^2 [kg m^2] (solid sphere)."""
    return 0.4 * mass * r**2


def rayleigh_time(radius, density, youngs_modulus, poisson_ratio):
    """Rayleigh wave time across a particle [s]:

    t_R = pi r sqrt(rho / G) / (0.1631 nu + 0.8766),  G = E / (2 (1 + nu)).
    """
    G = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    return math.pi * radius * math.sqrt(density / G) / (0.1631 * poisson_ratio + 0.8766)


def hertz_contact_time(m_eff, r_eff, E_eff, impact_speed):
    """Duration of an elastic Hertz collision [s]: t_H = 2.87 (m*^2 / (R* E*^2 v))^(1/5)."""
    return 2.87 * (m_eff**2 / (r_eff * E_eff**2 * impact_speed)) ** 0.2
