"""Host side of a run: building the initial SimState and advancing it chunk by chunk.

Each chunk is one jitted ``lax.scan``. After a chunk the host checks the status:
a neighbour overflow is recovered by reallocating larger capacities and redoing
the chunk from its start (so nothing is lost and the result is that of a run
with ample capacity); a non-finite value or an excessive overlap raises
``SimulationFailure`` naming the step and the particle, with the last good
state kept for a checkpoint.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem._pytree import replace
from jaxdem.contact.force_model import ForceModel, interaction_range
from jaxdem.contact.geometry_superquadric import MIDWAY_STATE
from jaxdem.domain import Domain
from jaxdem.forces import Params, compute_forces
from jaxdem.neighbors import NeighborList, neighbor_list, remap_pair_history
from jaxdem.step import STATUS_NEIGHBOR_OVERFLOW, STATUS_OK, STATUS_TEXT, SimState, make_step, run_chunk


class SimulationFailure(RuntimeError):
    """A run that blew up: ``step``, ``particle``, ``reason`` and the last good ``state``."""

    def __init__(self, reason, step, particle, state, checkpoint=None):
        self.reason, self.step, self.particle, self.state, self.checkpoint = reason, step, particle, state, checkpoint
        where = f"; last good state written to {checkpoint}" if checkpoint else ""
        super().__init__(f"simulation stopped at step {step}: {reason} (particle {particle}){where}")


@dataclasses.dataclass
class Simulation:
    """A domain, a force model and run controls; holds the compiled step.

    skin: Verlet skin [m]. max_overlap_fraction: a contact overlap beyond this
    fraction of the smaller radius stops the run.
    """

    domain: Domain
    model: ForceModel
    max_radius: float
    d_max: float
    skin: float
    max_overlap_fraction: float = 0.5
    capacity_factor: float = 1.25
    superquadric: bool = False
    shape_exponent: int | None = None

    def __post_init__(self):
        """max_radius: the largest bounding radius [m]; superquadric: any non-sphere particles;
        shape_exponent: n when every superquadric has n1 = n2 = n, an even integer (integer-power
        fast path of the midway solve, about 2x faster; checked by ``initial_state``)."""
        reach = interaction_range(self.model, self.d_max)
        self.cutoff = 2.0 * self.max_radius + reach
        self.neighbor_fns = neighbor_list(self.domain, self.cutoff, self.skin)
        self.step_fn = make_step(self.domain, self.model, self.neighbor_fns, self.max_overlap_fraction,
                                 superquadric=self.superquadric, reach=reach,
                                 shape_exponent=self.shape_exponent)
        self._chunk = jax.jit(lambda s, prm, n: run_chunk(self.step_fn, s, prm, n), static_argnums=2)
        self._build = jax.jit(self.neighbor_fns.build, static_argnums=(2, 3))
        self._forces = jax.jit(lambda p, pi, pj, t, wt, mid, prm: compute_forces(
            self.domain, self.model, p, pi, pj, t, wt, prm, jnp.zeros_like(prm.dt), midway=mid,
            superquadric=self.superquadric, reach=reach, staged=False, shape_exponent=self.shape_exponent))  # all listed pairs: measures the near count
        self.n_reallocations = 0

    # -- state -----------------------------------------------------------------
    def initial_state(self, particles, params: Params, pair_capacity=None, cell_capacity=None,
                      near_capacity=None) -> SimState:
        """Allocate the neighbour list and evaluate the forces at t = 0.

        pair_capacity, cell_capacity, near_capacity (superquadric midway-solve buffer):
        fixed capacities instead of measured ones (too small ones overflow and are
        grown by ``advance``).
        """
        self.check_shapes(particles)
        nbrs = self.neighbor_fns.allocate(particles.position, particles.active, self.capacity_factor,
                                          capacity=pair_capacity, cell_capacity=cell_capacity)
        n = particles.position.shape[0]
        sim = SimState(particles=particles, neighbors=nbrs, tangential=jnp.zeros((nbrs.capacity, 3)),
                       midway=jnp.zeros((nbrs.capacity, MIDWAY_STATE)), newton_iterations=jnp.asarray(0),
                       newton_failures=jnp.asarray(0), newton_pairs=jnp.asarray(0), near_pairs=jnp.asarray(0),
                       wall_tangential=jnp.zeros((n, 2, 3)), step=jnp.asarray(0, jnp.int64),
                       contacts=jnp.asarray(0), wall_contacts=jnp.asarray(0),
                       max_overlap_ratio=jnp.asarray(0.0), status=jnp.asarray(STATUS_OK, jnp.int32),
                       failed_step=jnp.asarray(-1, jnp.int64), failed_particle=jnp.asarray(-1, jnp.int64))
        while bool(sim.neighbors.did_overflow):  # forces must never see a truncated list
            sim = self.reallocate(sim, grow_near=False)
        sim = self.refresh_forces(sim, params)
        if self.superquadric:
            # the first evaluation solves every pair in range and leaves each its gap bound; a second
            # one counts the pairs not retired by it, which sizes the midway-solve buffer
            sim = self.refresh_forces(sim, params)
            q = int(math.ceil(int(sim.near_pairs) * self.capacity_factor * 1.25)) + 16
            q = q if near_capacity is None else max(q, int(near_capacity))
            sim = replace(sim, neighbors=dataclasses.replace(sim.neighbors, near_capacity=q))
        return sim

    def check_shapes(self, particles):
        """ValueError unless the particles fit the compiled shape settings (superquadric, shape_exponent)."""
        shape_id = np.asarray(particles.shape_id)
        if shape_id.any() and not self.superquadric:
            raise ValueError("Simulation(superquadric=False) got superquadric particles; set superquadric=True")
        if self.shape_exponent is not None and shape_id.any():
            n12 = np.asarray(particles.shape)[shape_id != 0, 3:]
            bad = np.nonzero(np.any(n12 != self.shape_exponent, axis=1))[0]
            if bad.size:
                raise ValueError(f"Simulation(shape_exponent={self.shape_exponent}) needs n1 = n2 = "
                                 f"{self.shape_exponent} for every superquadric; one has (n1, n2) = "
                                 f"{tuple(float(v) for v in n12[bad[0]])}: use shape_exponent=None for mixed shapes")

    def refresh_forces(self, sim: SimState, params: Params) -> SimState:
        """Recompute forces and torques at the current state without advancing the springs."""
        nb = sim.neighbors
        fr = self._forces(sim.particles, nb.i, nb.j, sim.tangential, sim.wall_tangential, sim.midway, params)
        return replace(sim, particles=replace(sim.particles, force=fr.force, torque=fr.torque), midway=fr.midway,
                       near_pairs=fr.near_pairs,
                       contacts=fr.contacts, wall_contacts=fr.wall_contacts, max_overlap_ratio=fr.max_overlap_ratio)

    def reallocate(self, sim: SimState, grow=1.5, at_least=(0, 0, 0), grow_list=True, grow_near=True) -> SimState:
        """New neighbour list with larger capacities at the current positions; history carried over.

        grow_list / grow_near: multiply the pair-list and cell capacities / the superquadric
        buffer by ``grow`` (grow what overflowed: every slot costs work on every step);
        each is also at least what the current positions need. at_least: (pair, cell,
        force-buffer) capacities not to go below (an ensemble's members share one set).
        """
        old: NeighborList = sim.neighbors
        p = sim.particles
        fresh = self.neighbor_fns.allocate(p.position, p.active, self.capacity_factor)
        list_grow = grow if grow_list else 1.0
        near_grow = grow if grow_near else 1.0
        m = max(fresh.capacity, int(math.ceil(old.capacity * list_grow)), at_least[0])
        c = max(fresh.cell_capacity, int(math.ceil(old.cell_capacity * list_grow)), at_least[1])
        pi, pj, n_pairs, overflow = self._build(p.position, p.active, m, c)
        near = 0 if not old.near_capacity else max(int(math.ceil(old.near_capacity * near_grow)),
                                                    int(math.ceil(int(sim.near_pairs) * 1.25)) + 16, at_least[2])
        nbrs = NeighborList(i=pi, j=pj, n_pairs=n_pairs, reference_position=p.position, reference_active=p.active,
                            did_overflow=overflow, n_builds=old.n_builds + 1, capacity=m, cell_capacity=c,
                            near_capacity=near)
        tang = remap_pair_history(old, nbrs, sim.tangential)
        mid = remap_pair_history(old, nbrs, sim.midway)
        self.n_reallocations += 1
        return replace(sim, neighbors=nbrs, tangential=tang, midway=mid, status=jnp.asarray(STATUS_OK, jnp.int32),
                       failed_step=jnp.asarray(-1, jnp.int64), failed_particle=jnp.asarray(-1, jnp.int64))

    # -- time stepping -----------------------------------------------------------
    def advance(self, sim: SimState, params: Params, n_steps: int) -> SimState:
        """Advance ``n_steps`` in one chunk, recovering from neighbour overflow."""
        for _ in range(20):
            out = self._chunk(sim, params, int(n_steps))
            status = int(out.status)
            if status == STATUS_OK:
                return out
            if status == STATUS_NEIGHBOR_OVERFLOW:
                list_full = bool(out.neighbors.did_overflow)
                sim = self.reallocate(sim, grow_list=list_full, grow_near=not list_full)
                continue
            raise SimulationFailure(STATUS_TEXT[status], int(out.failed_step), int(out.failed_particle), sim)
        raise RuntimeError("neighbour list kept overflowing after 20 reallocations")
