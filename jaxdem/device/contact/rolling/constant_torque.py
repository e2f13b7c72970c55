"""Rolling resistance by a constant directional torque (Zhou et al. 1999; model A of Ai et al., Powder
Technol. 206 (2011) 269):

    M_i = -mu_r R* F_N w / |w|,   w = (omega_i - omega_j) - ((omega_i - omega_j) . n) n,

the relative angular velocity in the tangent plane (twisting about n is not resisted), F_N the normal
load of the Coulomb limit (|F_el + 2 F_c|, docs/physics.md), mu_r the pair's rolling friction coefficient
[-]; the torque on j is -M_i. It dissipates energy only (M_i . w <= 0) and is bounded by mu_r R* F_N.
A torque of that size would reverse a slow relative rotation within one step and make a body at rest
chatter (the known fault of model A); it is capped at the torque that stops the relative rotation in
one step, |w| / (dt (1/I_i + 1/I_j)), so a rolling body comes to rest and stays there. With dt = 0 (a
force evaluation that advances nothing) the full torque acts.
"""
import jax.numpy as jnp

from jaxdem.device.contact.registry import RollingLaw, register
from jaxdem.device.small_vectors import dot


def constant_torque(omega_rel, n, r_eff, load, mu_r, inv_inertia, dt, in_contact):
    """(P, 3) rolling-resistance torque on i [N m] (module docstring); inv_inertia = 1/I_i + 1/I_j [1/(kg m^2)]."""
    w = omega_rel - dot(omega_rel, n)[..., None] * n
    speed = jnp.sqrt(dot(w, w))
    moving = in_contact & (speed > 0)
    full = mu_r * r_eff * load
    stop = speed / jnp.where(dt * inv_inertia > 0, dt * inv_inertia, 1.0)
    size = jnp.where(dt * inv_inertia > 0, jnp.minimum(full, stop), full)
    return jnp.where(moving[..., None], -(size / jnp.where(moving, speed, 1.0))[..., None] * w, 0.0)


register(RollingLaw(name="constant_torque", torque=constant_torque,
                    doc="constant directional torque mu_r R* F_N against the relative rolling"))
