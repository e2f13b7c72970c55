"""Force models composed from the separate laws (as LAMMPS ``pair granular`` does).

============  ==========  ==============  ==================  =================
model         normal      damping         tangential          non-bonded
============  ==========  ==============  ==================  =================
``hertz``     Hertz       Tsuji (e)       spring + history    --
``jkr``       JKR         Tsuji (e)       spring + history    --
``jkr+vdw``   JKR         Tsuji (e)       spring + history    van der Waals
============  ==========  ==============  ==================  =================

The scalar normal force (positive = repulsive) of a pair is

    F_n = F_el(delta) - eta_n (v_rel . n) - F_vdW(delta)

with F_el, eta_n only while delta > 0 (the paper's contact breaks at delta = 0)
and F_vdW for delta >= -D_max. The force on i is -F_n n + F_t, on j its
negative. The Coulomb limit uses F_N = |F_el + 2 F_c|, F_c = 3 pi gamma R*.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaxdem._pytree import pytree_dataclass
from jaxdem.contact._safe import safe_sqrt
from jaxdem.contact.damping.tsuji import damping_coefficient, normal_stiffness, tangential_stiffness
from jaxdem.contact.geometry_sphere import ContactGeometry
from jaxdem.contact.nonbonded.vdw import force_vdw
from jaxdem.contact.normal.hertz import normal_force_hertz
from jaxdem.contact.normal.jkr import contact_radius_jkr, normal_force_jkr_from_radius
from jaxdem.contact.tangential.spring_history import tangential_force
from jaxdem.materials import pull_off_force
from jaxdem.small_vectors import dot

FORCE_MODELS = ("hertz", "jkr", "jkr+vdw")
DAMPING_STIFFNESS = ("overlap", "contact_radius")


@dataclasses.dataclass(frozen=True)
class ForceModel:
    """Static description of a force model (hashable: part of the jit cache key).

    damping_stiffness: "overlap" takes S_n = 2 E* sqrt(R* delta) as Tsuji's form
    has it (default); "contact_radius" takes S_n = 2 E* a with the JKR contact
    radius a, which stays finite at delta = 0 and damps far more.
    """

    name: str = "jkr+vdw"
    damping_stiffness: str = "overlap"

    def __post_init__(self):
        if self.name not in FORCE_MODELS:
            raise ValueError(f"force_model.model = {self.name!r} is not allowed; choose one of {FORCE_MODELS}")
        if self.damping_stiffness not in DAMPING_STIFFNESS:
            raise ValueError(f"force_model.damping_stiffness = {self.damping_stiffness!r} is not allowed; "
                             f"choose one of {DAMPING_STIFFNESS}")

    @property
    def adhesion(self):
        return self.name in ("jkr", "jkr+vdw")

    @property
    def van_der_waals(self):
        return self.name == "jkr+vdw"


@pytree_dataclass
class PairProperties:
    """Reduced quantities of interacting pairs (arrays broadcast over pairs)."""

    r_eff: jnp.ndarray
    m_eff: jnp.ndarray
    E_eff: jnp.ndarray
    G_eff: jnp.ndarray
    gamma: jnp.ndarray
    restitution: jnp.ndarray
    friction: jnp.ndarray
    d_min: jnp.ndarray
    d_max: jnp.ndarray


@pytree_dataclass
class PairForce:
    force_i: jnp.ndarray  # (P, 3) [N] total force on i (on j: the negative)
    history: jnp.ndarray  # (P, 3) [m] updated tangential spring
    in_contact: jnp.ndarray  # (P,) bool, delta > 0
    normal_force: jnp.ndarray  # (P,) [N] scalar F_n, positive = repulsive


def elastic_normal_force(model: ForceModel, overlap, props: PairProperties):
    """(F_el [N], contact radius a [m]) for delta > 0; F_el = 0 where delta <= 0."""
    if model.adhesion:
        a = contact_radius_jkr(overlap, props.r_eff, props.E_eff, props.gamma)
        f = normal_force_jkr_from_radius(a, props.r_eff, props.E_eff, props.gamma)
    else:
        a = safe_sqrt(props.r_eff * overlap)
        f = normal_force_hertz(overlap, props.r_eff, props.E_eff)
    return jnp.where(overlap > 0, f, 0.0), a


def pair_force(model: ForceModel, geom: ContactGeometry, v_rel, props: PairProperties,
               history, dt, attraction=True):
    """Force on i from j for pairs with geometry ``geom``.

    v_rel: velocity of j relative to i at the contact point [m/s], (P, 3).
    history: tangential spring xi [m], (P, 3). ``attraction=False`` switches
    adhesion and van der Waals off (the top plate).
    """
    delta = geom.overlap
    n = geom.normal
    in_contact = delta > 0
    gamma = props.gamma if attraction else jnp.zeros_like(props.gamma)
    props = dataclasses.replace(props, gamma=gamma)
    f_el, a = elastic_normal_force(model, delta, props)
    a_overlap = safe_sqrt(props.r_eff * delta)
    a_damp = a if (model.damping_stiffness == "contact_radius" and model.adhesion) else a_overlap
    eta_n = damping_coefficient(props.restitution, normal_stiffness(a_damp, props.E_eff), props.m_eff)
    v_n = dot(v_rel, n)
    f_n = jnp.where(in_contact, f_el - eta_n * v_n, 0.0)
    if model.van_der_waals and attraction:
        f_n = f_n - force_vdw(delta, props.r_eff, props.gamma, props.d_min, props.d_max)
    # tangential
    v_t = v_rel - v_n[..., None] * n
    k_t = tangential_stiffness(a_overlap, props.G_eff)
    eta_t = damping_coefficient(props.restitution, k_t, props.m_eff)
    f_c = pull_off_force(props.gamma, props.r_eff) if model.adhesion else 0.0
    limit = props.friction * jnp.abs(f_el + 2.0 * f_c)
    f_t, history = tangential_force(history, v_t, n, k_t, eta_t, limit, in_contact, dt)
    force_i = -f_n[..., None] * n + f_t
    return PairForce(force_i=force_i, history=history, in_contact=in_contact, normal_force=f_n)


def interaction_range(model: ForceModel, d_max):
    """How far beyond touching two surfaces interact [m]: D_max with vdW, else 0."""
    return float(d_max) if model.van_der_waals else 0.0
