"""The jitted DEM step: a pure function of (SimState, Params).

One step = half kick, drift (wrapped), neighbour update (rebuild on skin/2
displacement, tangential history remapped), forces, half kick, health check: ``make_advance``, over
the particles of a space (``OneDevice``; a slab decomposition's device: ``decomposition.SlabSpace``).
Once ``status`` is not OK the state freezes, so the host can see the step and
the particle that failed.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass, replace
from jaxdem.device.forces import Params, compute_forces
from jaxdem.device.integrate import (drift, half_kick, half_kick_rigid, half_kick_rotation_isotropic, rotate_orientation,
                                     rotation_step_rigid, surface_motion_bound)
from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.neighbors import NeighborList

STATUS_OK = 0
STATUS_NEIGHBOR_OVERFLOW = 1
STATUS_NON_FINITE = 2
STATUS_OVERLAP = 3
STATUS_TEXT = {STATUS_OK: "ok", STATUS_NEIGHBOR_OVERFLOW: "neighbour list overflow",
               STATUS_NON_FINITE: "non-finite position, velocity, orientation, force or torque",
               STATUS_OVERLAP: "overlap beyond the allowed fraction of the radius"}


@pytree_dataclass
class SimState:
    """The state a step maps to the next: the particles, the neighbour list with each pair's springs [m] and
    geometry state, the wall springs, the step count, the last step's contact counts, largest overlap ratio
    and wall forces [N], and the health status (which step and particle failed)."""
    particles: object  # ParticleState
    neighbors: NeighborList
    tangential: jnp.ndarray  # (P, 3 C) tangential springs of each listed pair's C contacts [m] (C: the family's
    # contacts_per_pair, 1 but for clumps)
    pair_state: jnp.ndarray  # (P, geometry.pair_state) each listed pair's geometry state (superquadrics: midway
    # warm start and gap bound; spheres: none)
    wall_tangential: jnp.ndarray  # (N, W, 3 C_w) springs against each wall of the domain [m] (C_w: contacts_per_body)
    step: jnp.ndarray  # () int64, steps done
    contacts: jnp.ndarray  # () pair contacts at the last step
    wall_contacts: jnp.ndarray  # ()
    max_overlap_ratio: jnp.ndarray  # () largest delta / r at the last step
    status: jnp.ndarray  # () int32, STATUS_*
    failed_step: jnp.ndarray  # () int64, -1 if none
    failed_particle: jnp.ndarray  # () int64, -1 if none
    pair_stats: object  # the shape family's statistics of the last step's pair pass (``PairPass.stats``: none for
    # spheres; the midway solve's iterations, failures, pairs solved and pairs in its buffer for superquadrics)
    wall_force: jnp.ndarray  # (W, 3) force of the particles on each wall at the last step [N]


def kick_drift(domain, geometry, p, dt):
    """The first half of a step: half kick, drift (wrapped), rotation. Returns the moved particles
    (velocities half-kicked) and, when the geometry tracks motion, each body's surface motion bound [m]."""
    v = half_kick(p.velocity, p.force, p.mass, dt, p.active)
    x = domain.wrap(drift(p.position, v, dt, p.active))
    if geometry.rigid_rotation:
        q, w = rotation_step_rigid(p.orientation, p.angular_velocity, p.torque, p.inertia, dt, p.active,
                                   quaternion_to_matrix)
    else:
        w = half_kick_rotation_isotropic(p.angular_velocity, p.torque, p.inertia, dt, p.active)
        q = rotate_orientation(p.orientation, jnp.where(p.active[:, None], w, 0.0), dt)
    motion = None
    if geometry.tracks_motion:  # how far each surface moved this step (lets far pairs skip the midway solve)
        motion = jnp.where(p.active, surface_motion_bound(v * dt, p.orientation, q, p.bounding_radius), 0.0)
    return replace(p, position=x, velocity=v, angular_velocity=w, orientation=q), motion


def kick_after(geometry, moved, fr, dt):
    """The second half of a step: the half kick with the new forces and torques (``ForceResult`` fr)."""
    v = half_kick(moved.velocity, fr.force, moved.mass, dt, moved.active)
    if geometry.rigid_rotation:
        w = half_kick_rigid(moved.orientation, moved.angular_velocity, fr.torque, moved.inertia, dt, moved.active,
                            quaternion_to_matrix)
    else:
        w = half_kick_rotation_isotropic(moved.angular_velocity, fr.torque, moved.inertia, dt, moved.active)
    return replace(moved, velocity=v, angular_velocity=w, force=fr.force, torque=fr.torque)


def non_finite(p, fr):
    """(N,) active particles with a non-finite position, velocity, orientation, force or torque."""
    ok = (jnp.all(jnp.isfinite(p.position), axis=1) & jnp.all(jnp.isfinite(p.velocity), axis=1)
          & jnp.all(jnp.isfinite(fr.force), axis=1) & jnp.all(jnp.isfinite(fr.torque), axis=1)
          & jnp.all(jnp.isfinite(p.orientation), axis=1) & jnp.all(jnp.isfinite(p.angular_velocity), axis=1))
    return ~ok & p.active


def step_status(overflow, any_bad, max_ratio, max_overlap_fraction):
    """STATUS_* of a step: overflow first, then non-finite values, then an excessive overlap."""
    return jnp.where(overflow, STATUS_NEIGHBOR_OVERFLOW,
                     jnp.where(any_bad, STATUS_NON_FINITE,
                               jnp.where(max_ratio > max_overlap_fraction, STATUS_OVERLAP, STATUS_OK)))


def running(sim: SimState, params: Params):
    """() bool: the state takes its next step (no failure, and the run's ``params.end_step`` not reached)."""
    return (sim.status == STATUS_OK) & (sim.step < params.end_step)


class OneDevice:
    """The space of a step on one device (the default of ``make_step``): every particle is here, the
    neighbour list is this device's, nothing is exchanged or reduced. A spatial decomposition gives
    ``make_advance`` another space with the same four hooks (``decomposition.SlabSpace``), each taking
    and returning its context ``ctx`` (here None):

        arrange(ctx, sim, moved, motion) -> ctx, moved, motion, wall_tangential, nbrs, tangential,
                                            pair_state, list_overflow    (the particles here, their list)
        counted(ctx, nbrs)       -> which pairs and particles the contact counters count (None: all)
        agree(ctx, list_overflow, near_overflow, bad, max_ratio) -> ctx, overflow, bad, any_bad, max_ratio
        culprit(ctx, failed, bad, any_bad, fr, max_ratio) -> the failed particle (-1: none)
    """

    def __init__(self, neighbor_fns, batch_axis=None):
        self.neighbor_fns, self.batch_axis = neighbor_fns, batch_axis

    def arrange(self, ctx, sim, moved, motion):
        """The neighbour list updated (rebuilt on skin/2 displacement), the pairs' history carried over."""
        nbrs, _, (tang, pair_state) = self.neighbor_fns.update(
            moved.position, sim.particles.active, sim.neighbors, batch_axis=self.batch_axis,
            radius=moved.bounding_radius, history=(sim.tangential, sim.pair_state))
        return ctx, moved, motion, sim.wall_tangential, nbrs, tang, pair_state, nbrs.did_overflow

    def counted(self, ctx, nbrs):
        """None: every pair and particle here is counted."""
        return None

    def agree(self, ctx, list_overflow, near_overflow, bad, max_ratio):
        """The flags as they are (one device: nothing to agree with); list and buffer overflows combined."""
        return ctx, list_overflow | near_overflow, bad, jnp.any(bad), max_ratio

    def culprit(self, ctx, failed, bad, any_bad, fr, max_ratio):
        """The particle that stopped a failed step: the first with a bad value, else the deepest overlap's (-1: none)."""
        return jnp.where(failed, jnp.where(any_bad, jnp.argmax(bad), fr.max_overlap_particle), -1)


def make_advance(domain, model, geometry, max_overlap_fraction, space, reach=0.0, batch_axis=None):
    """Return ``advance(sim, params, ctx=None) -> (sim, ctx)``: one step (half kick, drift, the space's
    arrangement and neighbour list, forces, half kick, health check) of the particles ``space`` holds
    (``OneDevice``: all; a slab decomposition's: one device's owned particles and halo), taken even when
    the state has failed or is at its last step (``make_step`` keeps such a state as it was)."""

    def advance(sim: SimState, params: Params, ctx=None):
        dt = params.dt
        moved, motion = kick_drift(domain, geometry, sim.particles, dt)
        ctx, moved, motion, wall_tangential, nbrs, tang, pair_state, list_overflow = space.arrange(ctx, sim, moved,
                                                                                                  motion)
        fr = compute_forces(domain, model, geometry, moved, nbrs.i, nbrs.j, tang, wall_tangential, params, dt,
                            pair_state=pair_state, reach=reach, near_capacity=nbrs.near_capacity,
                            batch_axis=batch_axis, motion=motion, counted=space.counted(ctx, nbrs),
                            time=(sim.step + 1) * dt)
        new_p = kick_after(geometry, moved, fr, dt)
        ctx, overflow, bad, any_bad, max_ratio = space.agree(ctx, list_overflow, fr.near_overflow,
                                                             non_finite(new_p, fr), fr.max_overlap_ratio)
        status = step_status(overflow, any_bad, max_ratio, max_overlap_fraction)
        failed = status != STATUS_OK
        return SimState(
            particles=new_p, neighbors=nbrs, tangential=fr.tangential, pair_state=fr.pair_state,
            wall_tangential=fr.wall_tangential, pair_stats=fr.pair_stats, wall_force=fr.wall_force,
            step=sim.step + 1, contacts=fr.contacts, wall_contacts=fr.wall_contacts, max_overlap_ratio=max_ratio,
            status=status.astype(jnp.int32), failed_step=jnp.where(failed, sim.step + 1, -1),
            failed_particle=space.culprit(ctx, failed, bad, any_bad, fr, max_ratio)), ctx

    return advance


def make_step(domain, model, geometry, neighbor_fns, max_overlap_fraction, reach=0.0, batch_axis=None):
    """Return ``step(sim, params) -> sim`` for a domain, force model, pair geometry and neighbour functions.

    geometry (static, ``shapes``): the shape family; with ``rigid_rotation`` the bodies turn
    by the rigid-body rotation with a general inertia tensor (body-frame splitting), else as isotropic
    spheres. batch_axis: name of the vmap axis when the step runs an ensemble (``jaxdem.host.ensemble``).
    """
    return keep_stopped(make_advance_step(domain, model, geometry, neighbor_fns, max_overlap_fraction, reach=reach,
                                          batch_axis=batch_axis))


def keep_stopped(advance_step):
    """``step(sim, params) -> sim``: ``advance_step``'s step where the state runs (``running``), the state as it
    was where it has failed or is at the run's last step."""
    def step(sim: SimState, params: Params) -> SimState:
        # the step is computed and not taken, a select per array (a cond around the step copied its pass-through
        # buffers: 158.9 -> 150.4 kernels a 1000-sphere step, cubes alike)
        new = advance_step(sim, params)
        ok = running(sim, params)
        return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, sim)

    return step


def make_advance_step(domain, model, geometry, neighbor_fns, max_overlap_fraction, reach=0.0, batch_axis=None):
    """``advance_step(sim, params) -> sim``: ``make_step``'s step without its keep-a-stopped-state select, for
    ``run_until``, whose loop takes no step from a stopped state."""
    advance = make_advance(domain, model, geometry, max_overlap_fraction, OneDevice(neighbor_fns, batch_axis),
                           reach=reach, batch_axis=batch_axis)
    return lambda sim, params: advance(sim, params)[0]


def run_chunk(step, sim, params, n_steps):
    """``n_steps`` steps as one ``lax.scan`` (n_steps static): reverse-differentiable (``rollout``)."""
    return jax.lax.scan(lambda c, _: (step(c, params), None), sim, None, length=n_steps)[0]


def run_until(advance_step, sim, params, n_steps):
    """Up to ``n_steps`` steps of ``advance_step`` (``make_advance_step``), ending early at the first state that
    stops (failed, or at ``params.end_step``): the result of ``run_chunk(step, ...)`` without a select per state
    array each step (a 300-cube step: ~30 kernels). A ``while_loop``: forward only (``run_chunk`` is
    the reverse-differentiable one); vmapped, it runs while any member runs, the others kept as they were."""
    def more(c):
        return (c[0] < n_steps) & running(c[1], params)
    return jax.lax.while_loop(more, lambda c: (c[0] + 1, advance_step(c[1], params)), (jnp.asarray(0), sim))[1]


def rollout(step, sim, params, n_chunks, chunk_steps):
    """n_chunks x chunk_steps steps, each chunk under ``jax.checkpoint``: reverse-mode
    memory grows with n_chunks, not with the number of steps."""
    chunk = jax.checkpoint(lambda s, prm: run_chunk(step, s, prm, chunk_steps))
    return jax.lax.scan(lambda c, _: (chunk(c, params), None), sim, None, length=n_chunks)[0]
