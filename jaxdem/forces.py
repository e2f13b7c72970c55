"""Total force and torque on every particle: pairs (half neighbour list), plates, gravity.

Pairs live in the dense half list ``idx`` (N, M): each pair once, in the row of
its smaller index. The force on i is summed along the row; the reaction on j
is scattered with a segment sum, so momentum balance is exact pair by pair.

Mixing rules for unlike materials: E*, G* as in materials.py; e and mu_s the
arithmetic mean, gamma the geometric mean, D_min, D_max the arithmetic mean.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem._pytree import pytree_dataclass
from jaxdem.contact.force_model import ForceModel, PairProperties, pair_force
from jaxdem.contact.geometry_sphere import sphere_plate, sphere_sphere
from jaxdem.domain import Domain
from jaxdem.materials import (Material, effective_mass, effective_radius, effective_shear_modulus,
                              effective_youngs_modulus)

FAR = -1.0  # overlap [m] given to empty neighbour slots: far outside every range


@pytree_dataclass
class Params:
    """Everything differentiable a step needs."""

    material: Material  # each field an array over material ids, shape (K,)
    wall: Material  # the plates' material (scalars)
    gravity: jnp.ndarray  # (3,) [m/s^2]
    dt: jnp.ndarray  # () [s]


@pytree_dataclass
class ForceResult:
    force: jnp.ndarray  # (N, 3)
    torque: jnp.ndarray  # (N, 3)
    tangential: jnp.ndarray  # (N, M, 3)
    wall_tangential: jnp.ndarray  # (N, 2, 3)
    contacts: jnp.ndarray  # () number of pair contacts (delta > 0)
    wall_contacts: jnp.ndarray  # ()
    overlap_ratio: jnp.ndarray  # (N,) largest delta / r of each particle (pairs and plates)


def _pair_properties(mat: Material, mi, mj, r_i, r_j, m_i, m_j):
    g = lambda f: (getattr(mat, f)[mi], getattr(mat, f)[mj])  # noqa: E731
    (E_i, E_j), (nu_i, nu_j) = g("youngs_modulus"), g("poisson_ratio")
    (e_i, e_j), (mu_i, mu_j), (ga_i, ga_j) = g("restitution"), g("friction"), g("surface_energy")
    (dn_i, dn_j), (dx_i, dx_j) = g("d_min"), g("d_max")
    return PairProperties(
        r_eff=effective_radius(r_i, r_j), m_eff=effective_mass(m_i, m_j),
        E_eff=effective_youngs_modulus(E_i, nu_i, E_j, nu_j),
        G_eff=effective_shear_modulus(E_i, nu_i, E_j, nu_j),
        gamma=jnp.sqrt(ga_i * ga_j), restitution=0.5 * (e_i + e_j), friction=0.5 * (mu_i + mu_j),
        d_min=0.5 * (dn_i + dn_j), d_max=0.5 * (dx_i + dx_j))


def _wall_properties(mat: Material, wall: Material, mi, r_i, m_i):
    E_i, nu_i = mat.youngs_modulus[mi], mat.poisson_ratio[mi]
    return PairProperties(
        r_eff=r_i, m_eff=m_i,
        E_eff=effective_youngs_modulus(E_i, nu_i, wall.youngs_modulus, wall.poisson_ratio),
        G_eff=effective_shear_modulus(E_i, nu_i, wall.youngs_modulus, wall.poisson_ratio),
        gamma=jnp.sqrt(mat.surface_energy[mi] * wall.surface_energy),
        restitution=0.5 * (mat.restitution[mi] + wall.restitution),
        friction=0.5 * (mat.friction[mi] + wall.friction),
        d_min=0.5 * (mat.d_min[mi] + wall.d_min), d_max=0.5 * (mat.d_max[mi] + wall.d_max))


def _velocity_at(v, omega, arm):
    return v + jnp.cross(omega, arm)


def compute_forces(domain: Domain, model: ForceModel, particles, idx, tangential, wall_tangential,
                   params: Params, dt) -> ForceResult:
    """Forces [N] and torques [N m] on all particles; updated tangential histories.

    ``dt`` advances the tangential springs (pass 0 to evaluate without advancing).
    """
    p = particles
    n, m_slots = idx.shape
    valid = idx < n
    j = jnp.where(valid, idx, 0)
    d = domain.displacement(p.position[:, None, :], p.position[j])
    geom = sphere_sphere(d, p.radius[:, None], p.radius[j])
    geom = type(geom)(overlap=jnp.where(valid, geom.overlap, FAR), normal=geom.normal,
                      arm_i=geom.arm_i, arm_j=geom.arm_j)
    v_i = _velocity_at(p.velocity[:, None, :], p.angular_velocity[:, None, :], geom.arm_i)
    v_j = _velocity_at(p.velocity[j], p.angular_velocity[j], geom.arm_j)
    props = _pair_properties(params.material, p.material_id[:, None], p.material_id[j],
                             p.radius[:, None], p.radius[j], p.mass[:, None], p.mass[j])
    pf = pair_force(model, geom, v_j - v_i, props, tangential, dt)
    f = jnp.where(valid[..., None], pf.force_i, 0.0)
    flat_j = j.reshape(-1)
    force = jnp.sum(f, axis=1) - jax.ops.segment_sum(f.reshape(-1, 3), flat_j, num_segments=n)
    torque = (jnp.sum(jnp.cross(geom.arm_i, f), axis=1)
              + jax.ops.segment_sum(jnp.cross(geom.arm_j, -f).reshape(-1, 3), flat_j, num_segments=n))
    contact = pf.in_contact & valid
    ratio_pair = jnp.where(contact, geom.overlap / jnp.minimum(p.radius[:, None], p.radius[j]), 0.0)
    ratio = jnp.maximum(jnp.max(ratio_pair, axis=1, initial=0.0),
                        jax.ops.segment_max(ratio_pair.reshape(-1), flat_j, num_segments=n))

    # plates: bottom (attracts) and top (contact only)
    wall_f, wall_t, wall_hist, wall_c = [], [], [], []
    wprops = _wall_properties(params.material, params.wall, p.material_id, p.radius, p.mass)
    if not domain.periodic_z:
        for k, (z_plate, up, attract) in enumerate(((domain.z_bottom, True, True),
                                                     (domain.z_top, False, False))):
            wg = sphere_plate(p.position[:, 2], p.radius, z_plate, up)
            v_rel = -_velocity_at(p.velocity, p.angular_velocity, wg.arm_i)
            wf = pair_force(model, wg, v_rel, wprops, wall_tangential[:, k], dt, attraction=attract)
            fw = jnp.where(p.active[:, None], wf.force_i, 0.0)
            wall_f.append(fw)
            wall_t.append(jnp.cross(wg.arm_i, fw))
            wall_hist.append(jnp.where(p.active[:, None], wf.history, 0.0))
            cw = wf.in_contact & p.active
            wall_c.append(jnp.sum(cw))
            ratio = jnp.maximum(ratio, jnp.where(cw, wg.overlap / p.radius, 0.0))
        force = force + wall_f[0] + wall_f[1]
        torque = torque + wall_t[0] + wall_t[1]
        wall_tangential = jnp.stack(wall_hist, axis=1)
        n_wall = wall_c[0] + wall_c[1]
    else:
        n_wall = jnp.asarray(0)
    force = force + jnp.where(p.active[:, None], p.mass[:, None] * params.gravity, 0.0)
    return ForceResult(force=force, torque=torque, tangential=jnp.where(valid[..., None], pf.history, 0.0),
                       wall_tangential=wall_tangential, contacts=jnp.sum(contact), wall_contacts=n_wall,
                       overlap_ratio=ratio)


def make_params(materials, dt, gravity=(0.0, 0.0, -9.81), wall=None) -> Params:
    """Params from one Material or a list of them (index = material id); the plates
    default to the first material."""
    mats = [materials] if isinstance(materials, Material) else list(materials)
    table = jax.tree.map(lambda *xs: jnp.asarray(xs, dtype=jnp.float64), *mats)
    wall = mats[0] if wall is None else wall
    wall = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), wall)
    return Params(material=table, wall=wall, gravity=jnp.asarray(gravity, dtype=jnp.float64),
                  dt=jnp.asarray(dt, dtype=jnp.float64))
