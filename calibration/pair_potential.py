"""Total potential energy between a pair of particles (paper §2.5, Eqs. 13-14).

U(delta) = U_ER + U_SA (+ U_vdW), zero at infinite separation, with the
repulsive force F_rep = dU/d delta (the paper's F_n = -F_rep = -dU/d delta).

Each registered law carries its energy (jaxdem/device/contact/registry.py): the normal law's (JKR:
U_JKR = G(a) - G(a0), exact in the contact radius, see normal/jkr.py) plus each non-bonded law's
(vdW: nonbonded/vdw.py energy_vdw), so U and F_rep = dU/d delta are those of the running model.

Equilibrium overlap, exact: with y = a^(3/2), F_JKR(a) = f_vdW (f_vdW = 0 for JKR
only, 4 pi gamma R* with vdW) is the quadratic (4E*/3R*) y^2 - 4 c E* y - f_vdW = 0.
The well depth is the separation energy from equilibrium, W = -U(delta_eq).
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.contact.force_model import ForceModel, PairProperties, elastic_normal_force, nonbonded_attraction
from jaxdem.device.contact.normal.jkr import adhesion_parameter, overlap_from_contact_radius_jkr
from jaxdem.device.materials import Material, effective_radius, effective_youngs_modulus

MODELS = ("jkr", "jkr+vdw")


@pytree_dataclass
class PairSystem:
    """What the pair potential depends on: reduced radius, modulus and the adhesion inputs."""

    r_eff: jnp.ndarray  # [m]
    E_eff: jnp.ndarray  # [Pa]
    gamma: jnp.ndarray  # [J/m^2]
    d_min: jnp.ndarray  # [m]
    d_max: jnp.ndarray  # [m]


def pair_system(material: Material, radius_i, radius_j=None, gamma=None) -> PairSystem:
    """Two particles of one material; radius_j=None means radius_j = radius_i, jnp.inf a plate."""
    radius_j = radius_i if radius_j is None else radius_j
    E = effective_youngs_modulus(material.youngs_modulus, material.poisson_ratio,
                                 material.youngs_modulus, material.poisson_ratio)
    return PairSystem(r_eff=effective_radius(radius_i, radius_j), E_eff=jnp.asarray(E, dtype=jnp.float64),
                      gamma=jnp.asarray(material.surface_energy if gamma is None else gamma, dtype=jnp.float64),
                      d_min=jnp.asarray(material.d_min, dtype=jnp.float64),
                      d_max=jnp.asarray(material.d_max, dtype=jnp.float64))


def _check_model(model):
    if model not in MODELS:
        raise ValueError(f"model = {model!r} is not allowed: a pair potential with a well needs one of {MODELS}")


def potential_energy(model, overlap, s: PairSystem):
    """U(delta) [J] for model "jkr" or "jkr+vdw"; zero at infinite separation."""
    _check_model(model)
    fm = ForceModel(model)
    u = fm.normal.energy(overlap, s)  # 0 for delta <= 0 (the law's contract, registry.NormalLaw)
    for law in fm.nonbonded:
        u = u + law.energy(overlap, s)
    return u


def normal_force(model, overlap, s: PairSystem):
    """Quasi-static repulsive normal force [N] from jaxdem's own laws (no damping)."""
    _check_model(model)
    props = PairProperties(r_eff=s.r_eff, m_eff=1.0, E_eff=s.E_eff, G_eff=1.0, gamma=s.gamma, restitution=1.0,
                           friction=0.0, d_min=s.d_min, d_max=s.d_max)
    fm = ForceModel(model)
    f, _ = elastic_normal_force(fm, overlap, props)
    return f - nonbonded_attraction(fm, overlap, props)


def equilibrium_contact_radius(model, s: PairSystem):
    """a at F = 0 [m], closed form (see module docstring)."""
    _check_model(model)
    c = adhesion_parameter(s.gamma, s.E_eff)
    R, E = s.r_eff, s.E_eff
    f = 4 * jnp.pi * s.gamma * R if model == "jkr+vdw" else 0.0
    y = 3 * R / (8 * E) * (4 * c * E + jnp.sqrt(16 * c**2 * E**2 + 16 * E * f / (3 * R)))
    return y ** (2.0 / 3.0)


def equilibrium_overlap(model, s: PairSystem):
    """delta_eq [m] where the quasi-static force vanishes (> 0 for gamma > 0)."""
    a = equilibrium_contact_radius(model, s)
    return overlap_from_contact_radius_jkr(a, s.r_eff, s.E_eff, s.gamma)


def well_depth(model, s: PairSystem):
    """W = U(inf) - U(delta_eq) = -U(delta_eq) [J]: the separation energy from equilibrium."""
    return -potential_energy(model, equilibrium_overlap(model, s), s)
