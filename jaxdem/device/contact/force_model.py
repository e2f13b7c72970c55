"""A force model: one normal law, the Tsuji damping, the tangential spring and any non-bonded laws.

The laws are registered by name (registry.py; one file each under normal/ and nonbonded/) and a
model is named by them, as LAMMPS ``pair granular`` composes its sub-models:

============  ==========  ==============  ==================  =================
model         normal      damping         tangential          non-bonded
============  ==========  ==============  ==================  =================
``hertz``     Hertz       Tsuji (e)       spring + history    --
``jkr``       JKR         Tsuji (e)       spring + history    --
``jkr+vdw``   JKR         Tsuji (e)       spring + history    van der Waals
``dmt``       DMT         Tsuji (e)       spring + history    --
============  ==========  ==============  ==================  =================

(any normal law combines with any non-bonded ones: "hertz+vdw", "dmt+vdw"). The scalar normal
force (positive = repulsive) of a pair is

    F_n = F_el(delta) - eta_n (v_rel . n) - sum F_nb(delta)

with F_el, eta_n only while delta > 0 (the paper's contact breaks at delta = 0)
and each non-bonded F_nb within its reach (vdW: delta >= -D_max). The force on i is
-F_n n + F_t, on j its negative. The Coulomb limit uses F_N = |F_el + 2 F_c| with the
normal law's pull-off force F_c (3 pi gamma R* for JKR, 0 for Hertz).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

import jaxdem.device.contact.nonbonded  # noqa: F401  (registers the non-bonded laws)
import jaxdem.device.contact.normal  # noqa: F401  (registers the normal laws)
import jaxdem.device.contact.rolling  # noqa: F401  (registers the rolling laws)
from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.contact._safe import safe_sqrt
from jaxdem.device.contact.damping.tsuji import damping_coefficient, normal_stiffness, tangential_stiffness
from jaxdem.device.contact.geometry import ContactGeometry
from jaxdem.device.contact.registry import NO_ROLLING, ROLLING_LAWS, NonBondedLaw, NormalLaw, rolling_names, split_model
from jaxdem.device.contact.tangential.spring_history import tangential_force
from jaxdem.device.small_vectors import dot

DAMPING_STIFFNESS = ("overlap", "contact_radius")
PRECISIONS = ("double", "mixed")  # of the contact work (the laws, the midway solve); positions and sums stay float64


@dataclasses.dataclass(frozen=True)
class ForceModel:
    """Static description of a force model (hashable: part of the jit cache key).

    name: "<normal>[+<non-bonded>...]" of registered laws (registry.py), e.g. "jkr+vdw".
    damping_stiffness: "overlap" takes S_n = 2 E* sqrt(R* delta) as Tsuji's form
    has it (default); "contact_radius" takes S_n = 2 E* a with the law's contact
    radius a (JKR: finite at delta = 0, damps far more; used only with adhesive laws).
    """

    name: str = "jkr+vdw"
    damping_stiffness: str = "overlap"
    rolling: str = NO_ROLLING  # the rolling-resistance law (registry.ROLLING_LAWS), "none": not resisted
    precision: str = "double"  # "mixed": the contact laws in float32 in each pair's own units (``pair_force``), and
    # the superquadric midway solve in float32 (``superquadric_pair``)

    def __post_init__(self):
        split_model(self.name)  # ValueError naming what is allowed
        if self.damping_stiffness not in DAMPING_STIFFNESS:
            raise ValueError(f"force_model.damping_stiffness = {self.damping_stiffness!r} is not allowed; "
                             f"choose one of {DAMPING_STIFFNESS}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision = {self.precision!r} is not allowed; choose one of {PRECISIONS}")
        if self.rolling not in rolling_names():
            raise ValueError(f"force_model.rolling = {self.rolling!r} is not allowed; choose one of {rolling_names()}")

    @property
    def rolling_law(self):
        """The RollingLaw, or None when rolling is not resisted."""
        return None if self.rolling == NO_ROLLING else ROLLING_LAWS[self.rolling]

    @property
    def normal(self) -> NormalLaw:
        """The registered normal law of the model name (``jkr``, ``dmt``, ``hertz``)."""
        return split_model(self.name)[0]

    @property
    def nonbonded(self) -> tuple[NonBondedLaw, ...]:
        """The registered non-bonded laws of the model name (``vdw`` in ``jkr+vdw``), in order."""
        return split_model(self.name)[1]

    @property
    def adhesion(self):
        """True when the normal law is adhesive (JKR, DMT)."""
        return self.normal.adhesive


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
    rolling_friction: jnp.ndarray = 0.0  # [-] (0: rolling not resisted)


@pytree_dataclass
class PairForce:
    """What the contact laws give each listed pair (or body-wall pair): the force on i [N], the updated
    tangential spring [m], whether it touches, the normal force F_n [N] (positive repulsive) and the load of
    the Coulomb and rolling limits [N]."""
    force_i: jnp.ndarray  # (P, 3) [N] total force on i (on j: the negative)
    history: jnp.ndarray  # (P, 3) [m] updated tangential spring
    in_contact: jnp.ndarray  # (P,) bool, delta > 0
    normal_force: jnp.ndarray  # (P,) [N] scalar F_n, positive = repulsive
    load: jnp.ndarray  # (P,) [N] the normal load of the Coulomb limit, |F_el + 2 F_c| (and of rolling friction)


def elastic_normal_force(model: ForceModel, overlap, props: PairProperties):
    """(F_el [N], contact radius a [m]) of the model's normal law for delta > 0; F_el = 0 where delta <= 0."""
    f, a = model.normal.elastic(overlap, props)
    return jnp.where(overlap > 0, f, 0.0), a


def nonbonded_attraction(model: ForceModel, overlap, props):
    """Sum of the model's non-bonded attractions [N] (>= 0, pulling the surfaces together)."""
    return sum((law.attraction(overlap, props) for law in model.nonbonded), jnp.zeros_like(overlap))


def pair_force(model: ForceModel, geom: ContactGeometry, v_rel, props: PairProperties,
               history, dt, attraction=True):
    """Force on i from j for pairs with geometry ``geom``.

    v_rel: velocity of j relative to i at the contact point [m/s], (P, 3).
    history: tangential spring xi [m], (P, 3). ``attraction=False`` switches
    adhesion and van der Waals off (the top plate); a (P,) bool array does so per pair (the contacts of
    several walls evaluated together). ``model.precision = "mixed"``: evaluated in float32
    in each pair's own units (``reduced_pair_force``); "double": in float64 and SI units.
    """
    if model.precision == "mixed":
        return reduced_pair_force(model, geom, v_rel, props, history, dt, attraction)
    return _pair_force(model, geom, v_rel, props, history, dt, attraction)


def reduced_pair_force(model: ForceModel, geom: ContactGeometry, v_rel, props: PairProperties, history, dt,
                       attraction=True, dtype=jnp.float32):
    """``pair_force`` evaluated in ``dtype`` (float32) in units of the pair itself: length L = R*, mass
    M = m*, time T = sqrt(m* / (E* R*)) (so R* = m* = E* = 1). Every law is written in consistent units,
    so it computes the same physics in these; in SI units float32 would underflow (the JKR closed form
    squares (R* c)^2 ~ 1e-21 m^3 and cubes R* delta ~ 1e-15 m^2). The inputs are scaled in float64
    before the cast, the results (force, spring, normal force, load) scaled back and returned in float64."""
    f64 = jnp.float64
    L, M = props.r_eff, props.m_eff
    T = jnp.sqrt(M / (props.E_eff * L))
    V, F = L / T, M * L / T**2
    col = lambda x: x[..., None]  # noqa: E731  (a per-pair scale over the vector components)
    cast = lambda x: jnp.asarray(x).astype(dtype)  # noqa: E731
    scaled = PairProperties(
        r_eff=cast(jnp.ones_like(L)), m_eff=cast(jnp.ones_like(M)), E_eff=cast(jnp.ones_like(L)),
        G_eff=cast(props.G_eff / props.E_eff), gamma=cast(props.gamma * T**2 / M),
        restitution=cast(props.restitution), friction=cast(props.friction), d_min=cast(props.d_min / L),
        d_max=cast(props.d_max / L), rolling_friction=cast(props.rolling_friction))
    normal = cast(geom.normal)
    g = ContactGeometry(overlap=cast(geom.overlap / L), normal=normal, arm_i=normal, arm_j=normal)  # (arms: unused)
    out = _pair_force(model, g, cast(v_rel / col(V)), scaled, cast(history / col(L)), cast(col(dt / T)), attraction)
    return PairForce(force_i=out.force_i.astype(f64) * col(F), history=out.history.astype(f64) * col(L),
                     in_contact=out.in_contact, normal_force=out.normal_force.astype(f64) * F,
                     load=out.load.astype(f64) * F)


def _pair_force(model: ForceModel, geom: ContactGeometry, v_rel, props: PairProperties,
                history, dt, attraction=True):
    delta = geom.overlap
    n = geom.normal
    in_contact = delta > 0
    per_pair = not isinstance(attraction, bool)  # a mask over the pairs
    if per_pair:
        gamma = jnp.where(attraction, props.gamma, 0.0)
    else:
        gamma = props.gamma if attraction else jnp.zeros_like(props.gamma)
    props = dataclasses.replace(props, gamma=gamma)
    f_el, a = elastic_normal_force(model, delta, props)
    a_overlap = safe_sqrt(props.r_eff * delta)
    a_damp = a if (model.damping_stiffness == "contact_radius" and model.adhesion) else a_overlap
    eta_n = damping_coefficient(props.restitution, normal_stiffness(a_damp, props.E_eff), props.m_eff)
    v_n = dot(v_rel, n)
    f_n = jnp.where(in_contact, f_el - eta_n * v_n, 0.0)
    if per_pair and model.nonbonded:
        f_n = jnp.where(attraction, f_n - nonbonded_attraction(model, delta, props), f_n)
    elif attraction is True:
        f_n = f_n - nonbonded_attraction(model, delta, props)
    # tangential
    v_t = v_rel - v_n[..., None] * n
    k_t = tangential_stiffness(a_overlap, props.G_eff)
    eta_t = damping_coefficient(props.restitution, k_t, props.m_eff)
    f_c = model.normal.pull_off(props)
    load = jnp.abs(f_el + 2.0 * f_c)
    limit = props.friction * load
    f_t, history = tangential_force(history, v_t, n, k_t, eta_t, limit, in_contact, dt)
    force_i = -f_n[..., None] * n + f_t
    return PairForce(force_i=force_i, history=history, in_contact=in_contact, normal_force=f_n, load=load)


def rolling_torque(model: ForceModel, geom: ContactGeometry, omega_rel, props: PairProperties, load, inv_inertia, dt,
                   in_contact):
    """The model's rolling-resistance torque on i [N m] (None when rolling is not resisted)."""
    law = model.rolling_law
    if law is None:
        return None
    return law.torque(omega_rel, geom.normal, props.r_eff, load, props.rolling_friction, inv_inertia, dt, in_contact)


def interaction_range(model: ForceModel, d_max):
    """How far beyond touching two surfaces interact [m]: the largest reach of the non-bonded laws, else 0."""
    return max((float(law.reach(d_max)) for law in model.nonbonded), default=0.0)
