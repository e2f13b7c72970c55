"""Tangential spring with history and a Coulomb limit (paper Eq. 7, Thornton 1991).

    F_t = -min(|k_t xi + eta_t v_t|, mu_s F_N) t,   k_t = 8 G* sqrt(R* delta)

xi is the tangential spring displacement accumulated over the contact's life
[m]. Each step it is first rotated into the current tangent plane (keeping its
length), then advanced by v_t dt. When the spring force exceeds the Coulomb
limit the spring is truncated to k_t |xi| = mu_s F_N (sliding). The normal load
is F_N = |F_JKR + 2 F_c| with F_c = 3 pi gamma R*; neither damping nor the van
der Waals force enters it.
"""
import jax.numpy as jnp

from jaxdem.device.small_vectors import dot


def _norm(v):
    sq = dot(v, v)[..., None]
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)


def project_to_tangent_plane(xi, normal):
    """Rotate xi into the plane normal to `normal`, keeping |xi| [m]."""
    length = _norm(xi)
    xi_t = xi - dot(xi, normal)[..., None] * normal
    length_t = _norm(xi_t)
    scale = jnp.where(length_t > 0, length / jnp.where(length_t > 0, length_t, 1.0), 0.0)
    return xi_t * scale


def tangential_force(xi, v_t, normal, k_t, eta_t, coulomb_limit, in_contact, dt):
    """Advance the spring and return (force on particle i [N], new xi [m]).

    xi and v_t are the displacement and velocity of j relative to i at the
    contact point (tangential part), so the force on i is +(k_t xi + eta_t v_t),
    capped at mu_s F_N. Out of contact the history is reset to zero.
    """
    xi = project_to_tangent_plane(xi, normal) + v_t * dt
    k = k_t[..., None]
    spring = k * xi
    spring_norm = _norm(spring)
    limit = coulomb_limit[..., None]
    slip = spring_norm > limit
    xi = jnp.where(slip, xi * (limit / jnp.where(slip, spring_norm, 1.0)), xi)
    trial = k * xi + eta_t[..., None] * v_t
    trial_norm = _norm(trial)
    over = trial_norm > limit
    force = jnp.where(over, trial * (limit / jnp.where(over, trial_norm, 1.0)), trial)
    inside = in_contact[..., None]
    return jnp.where(inside, force, 0.0), jnp.where(inside, xi, 0.0)
