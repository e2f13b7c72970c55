"""DMT adhesive contact (Derjaguin, Muller & Toporov 1975), registered as the normal law "dmt".

The surfaces deform as in Hertz and the adhesion acts as a constant pull while they touch:

    F_DMT = 4/3 E* sqrt(R*) delta^(3/2) - 2 pi w R*,   w = 2 gamma  (gamma: one surface)

so the pull-off force is F_c = 4 pi gamma R* (the JKR one is 3 pi gamma R*), reached as
delta -> 0+, where the contact breaks (as for the paper's JKR). Contact radius a = sqrt(R* delta).
Energy U = 8/15 E* sqrt(R*) delta^(5/2) - F_c delta (dU/d delta = F_DMT). The equilibrium
overlap without load is delta_eq = (3 F_c / (4 E* sqrt(R*)))^(2/3). DMT suits small, stiff
particles with little adhesion (Tabor parameter well below 1), JKR the soft, strongly adhesive ones.
"""
import jax.numpy as jnp

from jaxdem.device.contact.normal.hertz import contact_radius_hertz, energy_hertz, normal_force_hertz
from jaxdem.device.contact.registry import NormalLaw, register


def pull_off_force_dmt(gamma, r_eff):
    """F_c = 2 pi w R* = 4 pi gamma R* [N]."""
    return 4.0 * jnp.pi * gamma * r_eff


def normal_force_dmt(overlap, r_eff, E_eff, gamma):
    """F_DMT = F_Hertz(delta) - 4 pi gamma R* [N], positive = repulsive, for delta > 0."""
    return normal_force_hertz(overlap, r_eff, E_eff) - pull_off_force_dmt(gamma, r_eff)


def equilibrium_overlap_dmt(r_eff, E_eff, gamma, load=0.0):
    """delta where F_DMT = -load [N] (load > 0 presses): ((F_c + load) / (4/3 E* sqrt(R*)))^(2/3)."""
    return ((pull_off_force_dmt(gamma, r_eff) + load) / (4.0 / 3.0 * E_eff * jnp.sqrt(r_eff))) ** (2.0 / 3.0)


DMT = register(NormalLaw(
    name="dmt", adhesive=True,
    elastic=lambda d, p: (normal_force_dmt(d, p.r_eff, p.E_eff, p.gamma), contact_radius_hertz(d, p.r_eff)),
    pull_off=lambda p: pull_off_force_dmt(p.gamma, p.r_eff),
    energy=lambda d, p: jnp.where(d > 0, energy_hertz(d, p.r_eff, p.E_eff)
                                  - pull_off_force_dmt(p.gamma, p.r_eff) * d, 0.0),
    doc="DMT: Hertz minus a constant pull 4 pi gamma R* while in contact"))
