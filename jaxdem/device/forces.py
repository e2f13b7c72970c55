"""Total force and torque on every particle: pairs (half neighbour list), plates, gravity.

Pairs come from the compacted half list (i < j, each pair once). Each pair's
force and torques are computed once and scattered onto i and j with one
segment sum, so the momentum balance is exact pair by pair.

Mixing rules for unlike materials: E*, G* as in materials.py; e and mu_s the
arithmetic mean, gamma the geometric mean, mu_r, D_min, D_max the arithmetic mean (docs/physics.md, Species).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.contact.force_model import ForceModel, PairProperties, pair_force, rolling_torque
from jaxdem.device.domain import Domain
from jaxdem.device.materials import (Material, effective_mass, effective_radius, effective_shear_modulus,
                              effective_youngs_modulus)

FAR = -1.0  # overlap [m] given to empty neighbour slots: far outside every range


@pytree_dataclass
class Params:
    """Everything differentiable a step needs."""

    material: Material  # each field an array over material ids, shape (K,)
    wall: Material  # the plates' material (scalars)
    gravity: jnp.ndarray  # (3,) [m/s^2]
    dt: jnp.ndarray  # () [s]
    end_step: jnp.ndarray  # () the run's last step: a state at it is not advanced (inf: none; a float, so
    # that jax.grad over Params sees no integer leaf)


@pytree_dataclass
class ForceResult:
    """One force pass: force [N] and torque [N m] on every particle, the updated springs [m], the contact
    counts, the largest overlap ratio and a particle of it, the family's pair state and statistics, whether its
    pair buffer overflowed, and the force [N] of the particles on each wall."""
    force: jnp.ndarray  # (N, 3)
    torque: jnp.ndarray  # (N, 3)
    tangential: jnp.ndarray  # (P, 3 C) each listed pair's springs (C = geometry.contacts_per_pair)
    wall_tangential: jnp.ndarray  # (N, W, 3 C_w) springs against each wall (C_w = geometry.contacts_per_body)
    contacts: jnp.ndarray  # () number of pair contacts (delta > 0)
    wall_contacts: jnp.ndarray  # ()
    max_overlap_ratio: jnp.ndarray  # () largest delta / r (pairs and plates)
    max_overlap_particle: jnp.ndarray  # () a particle of that contact
    pair_state: jnp.ndarray  # (P, geometry.pair_state) e.g. superquadric midway warm starts and gap bounds
    pair_stats: object  # the shape family's statistics of the pair pass (``PairPass.stats``)
    near_overflow: jnp.ndarray  # () bool, the family's pair buffer (near_capacity) was too small
    wall_force: jnp.ndarray  # (W, 3) force of the particles on each wall of ``domain.wall_list`` [N]


def _pair_properties(a: Material, b: Material, r_i, r_j, m_i, m_j):
    """Reduced properties of partners i and j with materials ``a`` and ``b`` (fields broadcast over pairs).

    A plate is a partner like any other, with r_j = m_j = inf (then R* = r_i, m* = m_i).
    """
    return PairProperties(
        r_eff=effective_radius(r_i, r_j), m_eff=effective_mass(m_i, m_j),
        E_eff=effective_youngs_modulus(a.youngs_modulus, a.poisson_ratio, b.youngs_modulus, b.poisson_ratio),
        G_eff=effective_shear_modulus(a.youngs_modulus, a.poisson_ratio, b.youngs_modulus, b.poisson_ratio),
        gamma=jnp.sqrt(a.surface_energy * b.surface_energy), restitution=0.5 * (a.restitution + b.restitution),
        friction=0.5 * (a.friction + b.friction), d_min=0.5 * (a.d_min + b.d_min), d_max=0.5 * (a.d_max + b.d_max),
        rolling_friction=0.5 * (a.rolling_friction + b.rolling_friction))


def _material_of(table: Material, material_id) -> Material:
    """Each particle's (or pair end's) material from the table over material ids."""
    return jax.tree.map(lambda x: x[material_id], table)


def _inverse_inertia(p, k):
    """1 / I of particles k: the mean of the principal moments (the rolling law's stop limit) [1/(kg m^2)]."""
    return 1.0 / jnp.mean(p.inertia[k], axis=-1)


def _velocity_at(v, omega, arm):
    return v + jnp.cross(omega, arm)


def compute_forces(domain: Domain, model: ForceModel, geometry, particles, pair_i, pair_j, tangential,
                   wall_tangential, params: Params, dt, pair_state=None, reach=0.0, near_capacity=0, batch_axis=None,
                   staged=True, motion=None, counted=None, time=0.0) -> ForceResult:
    """Forces [N] and torques [N m] on all particles; updated tangential histories and pair states.

    geometry (static): the shape family's pair geometry (``contact.geometry``: sphere, superquadric);
    pair_i, pair_j: the half pair list (padded with N). ``dt`` advances the
    tangential springs (pass 0 to evaluate without advancing them). pair_state: the geometry's
    per-pair state (None: zeros, e.g. no warm starts); reach: range beyond contact [m].
    near_capacity (static): when > 0, a superquadric pass compacts the pairs within their bounding spheres'
    range and not retired into a buffer of this size before the midway-point solve (``near_overflow`` if it is
    too small; the host then grows it). batch_axis: vmap axis name of an ensemble.
    staged: the two-stage midway solve (``superquadric_pair``); False gives every pair its
    full iteration cap (used for the forces at t = 0, when no pair is warm yet).
    motion: (N,) bound on how far any surface point of each particle moved since the last
    evaluation [m] (``integrate.surface_motion_bound``; None: not moved). A superquadric pair
    whose stored gap bound less the two motions still exceeds ``reach`` is retired: no solve
    and no force this step (it is certainly out of range), its bound carried on.
    counted: ((P,) pairs, (N,) particles) whose contacts ``contacts`` and ``wall_contacts`` (and the wall
    forces) count (None: all; a device of a spatial decomposition counts the pairs and particles it reports).
    time: the time of this evaluation [s], where the walls of ``domain.wall_list`` are (a moving wall's
    position and velocity, ``walls.Motion``); each wall is a contact partner of infinite radius and mass
    with the plates' material ``params.wall``, its own tangential spring per particle, and the non-bonded
    laws only where it ``attracts``.
    """
    p = particles
    n = p.position.shape[0]
    valid = pair_i < n
    i = jnp.where(valid, pair_i, 0)
    j = jnp.where(valid, pair_j, 0)
    d = domain.displacement(p.position[i], p.position[j])
    if pair_state is None:
        pair_state = jnp.zeros(pair_i.shape + (geometry.pair_state,))
    pp = geometry.pairs(p, i, j, d, valid, pair_state, motion=motion, reach=reach, near_capacity=near_capacity,
                        batch_axis=batch_axis, staged=staged, precision=model.precision)
    ok, geom = pp.ok, pp.geometry
    per_pair = geometry.contacts_per_pair
    pair_of = None  # the listed pair of each contact (None: contact k is pair k)
    if pp.slot is None:  # the pass computed the whole list, in order (per_pair contacts a pair)
        spring = tangential
        if per_pair > 1:
            spring = tangential.reshape(-1, 3)
            pair_of = jnp.repeat(jnp.arange(pair_i.shape[0]), per_pair)
            i, j = i[pair_of], j[pair_of]
    else:  # the pass computed a buffer of the list's slots
        pair_of = pp.slot
        i, j, spring = i[pp.slot], j[pp.slot], tangential[pp.slot]
    r_i, r_j = (p.radius[i], p.radius[j]) if pp.radius is None else pp.radius
    vm = ok[:, None]
    geom = type(geom)(overlap=jnp.where(ok, geom.overlap, FAR), normal=jnp.where(vm, geom.normal, 0.0),
                      arm_i=jnp.where(vm, geom.arm_i, 0.0), arm_j=jnp.where(vm, geom.arm_j, 0.0))
    v_i = _velocity_at(p.velocity[i], p.angular_velocity[i], geom.arm_i)
    v_j = _velocity_at(p.velocity[j], p.angular_velocity[j], geom.arm_j)
    props = _pair_properties(_material_of(params.material, p.material_id[i]),
                             _material_of(params.material, p.material_id[j]), r_i, r_j, p.mass[i], p.mass[j])
    pf = pair_force(model, geom, v_j - v_i, props, spring, dt)
    f = jnp.where(vm, pf.force_i, 0.0)
    m_i, m_j = jnp.cross(geom.arm_i, f), jnp.cross(geom.arm_j, -f)
    roll = rolling_torque(model, geom, p.angular_velocity[i] - p.angular_velocity[j], props, pf.load,
                          _inverse_inertia(p, i) + _inverse_inertia(p, j), dt, pf.in_contact & ok)
    if roll is not None:
        m_i, m_j = m_i + roll, m_j - roll
    load_i = jnp.concatenate([f, m_i], axis=1)
    load_j = jnp.concatenate([-f, m_j], axis=1)
    load = jax.ops.segment_sum(jnp.concatenate([load_i, load_j]), jnp.concatenate([i, j]), num_segments=n)
    force, torque = load[:, :3], load[:, 3:]
    spring = jnp.where(vm, pf.history, 0.0)
    if pp.slot is not None:  # slots outside the buffer are out of contact: no spring
        spring = jnp.zeros_like(tangential).at[jnp.where(ok, pp.slot, tangential.shape[0])].set(spring, mode="drop")
    elif per_pair > 1:
        spring = spring.reshape(tangential.shape)
    contact = pf.in_contact & ok
    count_pair = contact if counted is None else contact & (counted[0] if pair_of is None else counted[0][pair_of])
    ratio_pair = jnp.where(contact, geom.overlap / jnp.minimum(r_i, r_j), 0.0)
    k = jnp.argmax(ratio_pair)
    max_ratio, culprit = ratio_pair[k], i[k]

    # walls: each a partner of infinite radius and mass (the floor attracts, the lid is contact only). Their
    # geometry wall by wall, their contact laws once for the contacts of every wall together (one copy of the
    # laws in the program, not one per wall), their sums onto the bodies wall by wall in the walls' order
    n_wall = jnp.asarray(0)
    walls = domain.wall_list
    on_walls = []
    if walls:
        per_body = geometry.contacts_per_body  # contacts of a body with a wall (particle-major)
        body = slice(None) if per_body == 1 else jnp.repeat(jnp.arange(n), per_body)  # each contact's body
        pb = p if per_body == 1 else jax.tree.map(lambda x: x[body], p)
        m = n * per_body  # contacts with one wall
        def per_particle(x):  # (N per_body, ...) contact values summed per body
            return x if per_body == 1 else x.reshape((n, per_body) + x.shape[1:]).sum(axis=1)
        wprops = _pair_properties(_material_of(params.material, pb.material_id), params.wall, geometry.wall_radius(p),
                                  jnp.inf, pb.mass, jnp.inf)
        geoms, v_rels = [], []
        for wall in walls:
            point, v_wall = wall.position_at(time)
            if wall.z_facing is not None:  # horizontal: the closed form along z (a fixed one's height a constant)
                wg = geometry.plate(p, point[2] if wall.motion.moves else wall.point[2], wall.z_facing > 0)
            else:
                wg = geometry.plane(p, point, jnp.asarray(wall.normal))
            v_contact = _velocity_at(pb.velocity, pb.angular_velocity, wg.arm_i)
            geoms.append(wg)
            v_rels.append(v_wall - v_contact if wall.motion.moves else -v_contact)
        n_w = len(walls)
        stacked = lambda xs: xs[0] if n_w == 1 else jnp.concatenate(xs)  # noqa: E731  (wall-major)
        wg_all = jax.tree.map(lambda *xs: stacked(xs), *geoms)
        props_all = jax.tree.map(lambda x: stacked([jnp.broadcast_to(x, (m,))] * n_w), wprops)
        attracts = [bool(wall.attracts) for wall in walls]  # all alike: the laws' static path
        attraction = attracts[0] if len(set(attracts)) == 1 else jnp.repeat(jnp.asarray(attracts), m)
        history = jnp.swapaxes(wall_tangential, 0, 1).reshape(n_w * m, 3)  # wall-major, as wall_tangential[:, w]
        active = stacked([pb.active] * n_w)
        wf = pair_force(model, wg_all, stacked(v_rels), props_all, history, dt, attraction=attraction)
        fw_all = jnp.where(active[:, None], wf.force_i, 0.0)
        torque_all = jnp.cross(wg_all.arm_i, fw_all)
        cw_all = wf.in_contact & active
        roll_all = rolling_torque(model, wg_all, stacked([pb.angular_velocity] * n_w), props_all, wf.load,
                                  stacked([_inverse_inertia(p, body)] * n_w), dt, cw_all)
        ratio_all = jnp.where(cw_all, wg_all.overlap / props_all.r_eff, 0.0)
        wall_tangential = jnp.swapaxes(jnp.where(active[:, None], wf.history, 0.0).reshape(n_w, n, -1), 0, 1)
        for w in range(n_w):
            k = slice(w * m, (w + 1) * m)
            fw_body = per_particle(fw_all[k])
            on_walls.append(-jnp.sum(fw_body if counted is None else jnp.where(counted[1][:, None], fw_body, 0.0),
                                     axis=0))
            force = force + fw_body
            torque = torque + per_particle(torque_all[k])
            if roll_all is not None:  # a wall does not turn
                torque = torque + per_particle(roll_all[k])
            cw = cw_all[k]
            n_wall = n_wall + jnp.sum(cw if counted is None else cw & counted[1][body])
            ratio_w = ratio_all[k]
            kw = jnp.argmax(ratio_w)
            culprit = jnp.where(ratio_w[kw] > max_ratio, kw if per_body == 1 else kw // per_body, culprit)
            max_ratio = jnp.maximum(max_ratio, ratio_w[kw])
    wall_force = jnp.stack(on_walls) if on_walls else jnp.zeros((0, 3))
    force = force + jnp.where(p.active[:, None], p.mass[:, None] * params.gravity, 0.0)
    return ForceResult(force=force, torque=torque, tangential=spring,
                       wall_tangential=wall_tangential, contacts=jnp.sum(count_pair), wall_contacts=n_wall,
                       max_overlap_ratio=max_ratio, max_overlap_particle=culprit, pair_state=pp.state,
                       pair_stats=pp.stats, near_overflow=pp.overflow, wall_force=wall_force)


def make_params(materials, dt, gravity=(0.0, 0.0, -9.81), wall=None, end_step=None) -> Params:
    """Params from one Material or a list of them (index = material id); the plates
    default to the first material. end_step: the step at which the state stops (the last of a run:
    its last chunk then ends there without a chunk of another length to compile; None: never)."""
    mats = [materials] if isinstance(materials, Material) else list(materials)
    table = jax.tree.map(lambda *xs: jnp.asarray(xs, dtype=jnp.float64), *mats)
    wall = mats[0] if wall is None else wall
    wall = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), wall)
    return Params(material=table, wall=wall, gravity=jnp.asarray(gravity, dtype=jnp.float64),
                  dt=jnp.asarray(dt, dtype=jnp.float64),
                  end_step=jnp.asarray(jnp.inf if end_step is None else float(end_step), dtype=jnp.float64))
