"""make_engine(...) -> Engine: the compiled step of one set of settings, as plain functions (jax-md style).

An ``Engine`` is frozen: its settings (domain, force model, reach, capacities' margin, shape
path, batch size) are fixed when it is built and it holds no state of its own. Its functions
take and return ``SimState``:

    engine = make_engine(domain, model, ...)       # a case's: jaxdem.host.case_engine.build(case)
    state = engine.initial_state(particles, params)   # neighbour list allocated, forces at t = 0
    state, regrowths = advance(engine, [state], params, n_steps)   # one chunk, overflow recovered

``engine.run_chunk(state, params, n)`` is the jitted loop of up to n steps (``step.run_until``: it ends
at a failed state or at ``params.end_step``; over the member axis when ``batch_size > 1``: ``jax.vmap``
with the neighbour rebuild decision shared). ``engine.step`` is the same step as a pure function that
keeps a stopped state as it was, for a caller's own (differentiable) scan: ``step.run_chunk``, ``rollout``.
A neighbour overflow is recovered by ``advance``: larger capacities at the chunk's start, the
chunk redone (so the result is that of a run with ample capacity); a non-finite value or an
excessive overlap raises ``SimulationFailure`` naming the step and the particle, with the last
good state kept for a checkpoint.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxdem.device._pytree import replace
from jaxdem.device.compiler import jit
from jaxdem.device.contact.force_model import ForceModel, interaction_range
from jaxdem.device.shapes import pair_geometry
from jaxdem.device.domain import Domain
from jaxdem.device.forces import Params, compute_forces
from jaxdem.device.neighbors import (NeighborFns, NeighborList, all_pairs_list, capacity_bucket, neighbor_list,
                                     remap_pair_history)
from jaxdem.device.step import (STATUS_NEIGHBOR_OVERFLOW, STATUS_OK, STATUS_TEXT, SimState, keep_stopped,
                                make_advance_step, run_until)

AXIS = "ensemble"  # the member axis of a batched engine
MAX_REGROWTHS = 20  # capacity regrowths of one chunk before giving up


class SimulationFailure(RuntimeError):
    """A run that blew up: ``step``, ``particle``, ``reason`` and the last good ``state``
    (``member``: its index in a batch)."""

    def __init__(self, reason, step, particle, state, checkpoint=None, member=0):
        self.reason, self.step, self.particle, self.state, self.checkpoint = reason, step, particle, state, checkpoint
        self.member = member
        where = f"; last good state written to {checkpoint}" if checkpoint else ""
        super().__init__(f"simulation stopped at step {step}: {reason} (particle {particle}){where}")


@dataclasses.dataclass(frozen=True)
class Engine:
    """The compiled functions of one set of settings (see the module docstring); no state.

    cutoff = 2 max_radius + reach (the force model's range beyond contact) [m]; skin: Verlet skin [m];
    max_overlap_fraction: a contact overlap beyond this fraction of the smaller radius stops the run;
    geometry: the particles' shape family (``contact.geometry``: sphere, superquadric; mixed runs use
    the superquadric one), which owns the per-pair state and the contact geometry.
    """

    domain: Domain
    model: ForceModel
    max_radius: float
    d_max: float
    skin: float
    max_overlap_fraction: float
    capacity_factor: float
    geometry: object
    batch_size: int
    reach: float
    cutoff: float
    neighbor_fns: NeighborFns
    step: Callable  # (SimState, Params) -> SimState, pure; batch axis AXIS when batch_size > 1
    run_chunk: Callable  # jitted (state, params, n_steps [static]) -> state; vmapped when batch_size > 1
    _build: Callable
    _forces: Callable
    member_sharding: object = None  # NamedSharding of the member axis over devices (None: one device)

    # -- state ---------------------------------------------------------------------------------
    def initial_state(self, particles, params: Params, pair_capacity=None, candidate_capacity=None,
                      near_capacity=None, chunk_steps=None, forces=True) -> SimState:
        """One member's state at t = 0: the neighbour list allocated, the forces evaluated.

        pair_capacity, candidate_capacity, near_capacity (superquadric midway-solve buffer): fixed
        capacities instead of measured ones (too small ones overflow and are grown by ``advance``).
        chunk_steps: the chunk length the state is advanced by next; when given (one member), the forces
        come from that chunk's program (``forces_by_chunk``) rather than a force pass compiled for them
        alone; bit for bit the force pass's but for superquadric pairs within reach, which that step solves
        as the time step does (a few Newton iterations, where the pass solves them to convergence), their
        buffer sized for every listed pair within reach. forces=False: the forces and contact counts left
        at zero, for a caller that computes them in its own program (``refresh_forces`` inside a traced
        observable; superquadrics still take their first pass: it sizes the buffer and gives each pair its
        warm start).
        """
        self.check_shapes(particles)
        nbrs = self.neighbor_fns.allocate(particles.position, particles.active, self.capacity_factor,
                                          capacity=pair_capacity, candidate_capacity=candidate_capacity,
                                          radius=particles.bounding_radius)
        n = particles.position.shape[0]
        g = self.geometry
        sim = SimState(particles=particles, neighbors=nbrs, tangential=jnp.zeros((nbrs.capacity, 3 * g.contacts_per_pair)),
                       pair_state=jnp.zeros((nbrs.capacity, g.pair_state)), pair_stats=g.empty_stats(),
                       wall_tangential=jnp.zeros((n, len(self.domain.wall_list), 3 * g.contacts_per_body)),
                       wall_force=jnp.zeros((len(self.domain.wall_list), 3)), step=jnp.asarray(0, jnp.int64),
                       contacts=jnp.zeros((), jnp.int64), wall_contacts=jnp.zeros((), jnp.int64),
                       max_overlap_ratio=jnp.zeros((), jnp.float64), status=jnp.asarray(STATUS_OK, jnp.int32),
                       failed_step=jnp.asarray(-1, jnp.int64), failed_particle=jnp.asarray(-1, jnp.int64))
        while bool(sim.neighbors.did_overflow):  # forces must never see a truncated list
            sim = self.reallocate(sim, grow_near=False)
        if not forces and not self.geometry.buffered:
            return sim
        if chunk_steps and self.batch_size == 1:
            if self.geometry.buffered:  # sized for every listed pair within reach (none retired before a pass)
                nb, p = sim.neighbors, sim.particles
                valid = nb.i < n
                i, j = jnp.where(valid, nb.i, 0), jnp.where(valid, nb.j, 0)
                need = self.geometry.start_buffer_need(p, i, j, self.domain.displacement(p.position[i], p.position[j]),
                                                       valid, self.reach)
                sim = _with_buffer_for(sim, need, self.capacity_factor, near_capacity)
            return self.forces_by_chunk(sim, params, chunk_steps)
        sim = self.refresh_forces(sim, params)
        if self.geometry.buffered:
            # the first evaluation solves every pair in range and leaves each its gap bound; a second
            # one counts the pairs not retired by it, which sizes the midway-solve buffer
            sim = self.refresh_forces(sim, params)
            sim = _with_buffer_for(sim, self.geometry.buffer_need(sim.pair_stats), self.capacity_factor, near_capacity)
        return sim

    def check_shapes(self, particles):
        """ValueError unless the particles fit the compiled pair geometry (its family, shape_exponent)."""
        why = self.geometry.unsupported(particles.shape_id, particles.shape)
        if why:
            raise ValueError(why)

    def refresh_forces(self, sim: SimState, params: Params) -> SimState:
        """Forces and torques recomputed at the current state, the springs not advanced."""
        nb = sim.neighbors
        fr = self._forces(sim.particles, nb.i, nb.j, sim.tangential, sim.wall_tangential, sim.pair_state, params,
                          sim.step)
        return _with_forces(sim, fr.force, fr.torque, fr)

    def forces_by_chunk(self, sim: SimState, params: Params, n_steps: int) -> SimState:
        """``refresh_forces`` computed by the program of ``run_chunk(., ., n_steps)``: one step of dt = 0
        taken (``end_step`` = step + 1: the loop ends there), its forces, torques,
        pair state, contact counts and wall forces kept, everything else as it was. A force pass costs about
        as much to compile as half a chunk; this costs one chunk's run instead (worth it when the next chunk
        is that program and a chunk is cheap; the forces equal the force pass's, bit for bit in the tests, but
        for superquadric pairs within reach: see ``initial_state``). One member; a superquadric state's buffer
        must be sized (``initial_state`` does it)."""
        if self.batch_size != 1:
            raise ValueError("Engine.forces_by_chunk takes one member; for a batch: "
                             "jaxdem.device.engine.forces_by_chunk(engine, states, stacked_params, n_steps)")
        sim = _strongly_typed(sim)
        prm = replace(params, dt=jnp.zeros_like(params.dt), end_step=jnp.asarray(float(sim.step) + 1.0, jnp.float64))
        out = self.run_chunk(sim, prm, n_steps)
        return _with_forces(sim, out.particles.force, out.particles.torque, out)

    def reallocate(self, sim: SimState, grow=1.5, at_least=(0, 0, 0), grow_list=True, grow_near=True) -> SimState:
        """A new neighbour list with larger capacities at the current positions; history carried over.

        grow_list / grow_near: multiply the pair-list and candidate capacities / the superquadric buffer
        by ``grow`` (grow what overflowed: every slot costs work on every step or rebuild); each is also at
        least what the current positions need. at_least: (pair, candidate, force-buffer) capacities not
        to go below (a batch's members share one set).
        """
        old: NeighborList = sim.neighbors
        p = sim.particles
        fresh = self.neighbor_fns.allocate(p.position, p.active, self.capacity_factor, radius=p.bounding_radius)
        list_grow = grow if grow_list else 1.0
        near_grow = grow if grow_near else 1.0
        m = capacity_bucket(max(fresh.capacity, int(math.ceil(old.capacity * list_grow)), at_least[0]))
        c = capacity_bucket(max(fresh.candidate_capacity, int(math.ceil(old.candidate_capacity * list_grow)), at_least[1]))
        pi, pj, n_pairs, overflow = self._build(p.position, p.active, m, c, p.bounding_radius)
        near = 0 if not old.near_capacity else capacity_bucket(max(
            int(math.ceil(old.near_capacity * near_grow)),
            int(math.ceil(self.geometry.buffer_need(sim.pair_stats) * 1.25)) + 16, at_least[2]))
        nbrs = NeighborList(i=pi, j=pj, n_pairs=n_pairs, reference_position=p.position, reference_active=p.active,
                            did_overflow=overflow, n_builds=old.n_builds + 1, capacity=m, candidate_capacity=c,
                            near_capacity=near)
        tang = remap_pair_history(old, nbrs, sim.tangential)
        state = remap_pair_history(old, nbrs, sim.pair_state)
        return replace(sim, neighbors=nbrs, tangential=tang, pair_state=state, status=jnp.asarray(STATUS_OK, jnp.int32),
                       failed_step=jnp.asarray(-1, jnp.int64), failed_particle=jnp.asarray(-1, jnp.int64))

    def advance(self, sim: SimState, params: Params, n_steps: int) -> SimState:
        """One member ``n_steps`` later in one chunk, overflow recovered (``advance`` for batches)."""
        if self.batch_size != 1:
            raise ValueError(f"Engine.advance runs one member; this engine is built for {self.batch_size}: "
                             "use jaxdem.device.engine.advance(engine, states, stacked_params, n_steps)")
        return advance(self, [sim], params, n_steps)[0][0]


def member_devices(batch_size: int, devices=None):
    """The devices a batch of ``batch_size`` members is spread over: ``devices`` (an int: the first
    that many local devices; None: all local devices), at most one device per member."""
    local = jax.local_devices()
    if devices is None:
        chosen = local
    elif isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices = {devices} is not allowed: this process has {len(local)} local "
                             f"device(s) ({local[0].platform}); give 1 to {len(local)}")
        chosen = local[:devices]
    else:
        chosen = list(devices)
    return chosen[:max(1, batch_size)]


def make_engine(domain: Domain, model: ForceModel, max_radius: float, d_max: float, skin: float,
                max_overlap_fraction: float = 0.5, capacity_factor: float = 1.25, geometry=None,
                batch_size: int = 1, devices=None, all_pairs: bool = False) -> Engine:
    """An Engine for these settings. max_radius: the largest bounding radius [m]; d_max: the
    van der Waals cut-off [m] (the reach of the force model's non-bonded laws); geometry: the shape
    family's pair geometry (``pair_geometry("superquadric", shape_exponent=8)``; None: spheres); batch_size: members
    advanced together (B > 1: the step vmapped over AXIS). devices (B > 1): a list of devices to
    spread the member axis over (a 1-D mesh, members split evenly; B must be a multiple of their
    number); None or one device: all members on the default device. all_pairs: list every pair of the
    few bodies instead of searching cells (``neighbors.all_pairs_list``: a pair impact, a small cluster)."""
    geometry = pair_geometry("sphere") if geometry is None else geometry
    reach = interaction_range(model, d_max)
    cutoff = 2.0 * max_radius + reach
    nfns = all_pairs_list(domain, cutoff, skin) if all_pairs else neighbor_list(domain, cutoff, skin, pair_reach=reach)
    axis = AXIS if batch_size > 1 else None
    advance_step = make_advance_step(domain, model, geometry, nfns, max_overlap_fraction, reach=reach, batch_axis=axis)
    step = keep_stopped(advance_step)
    if batch_size > 1:
        def dem_chunk(s, prm, n):  # the name compilation logs show (host/compilation.CHUNK_NAME)
            return jax.vmap(lambda a, b: run_until(advance_step, a, b, n), axis_name=AXIS)(s, prm)
    else:
        def dem_chunk(s, prm, n):
            return run_until(advance_step, s, prm, n)
    own = geometry.xla_default_emitters  # the family's choice of XLA fusion emitters (device/compiler.py)
    chunk = jit(dem_chunk, own, static_argnums=2)  # a static count: a traced one ran ~5 % slower here
    def force_pass(p, pi, pj, t, wt, state, prm, step=0):  # all listed pairs (walls where they are at step)
        return compute_forces(domain, model, geometry, p, pi, pj, t, wt, prm, jnp.zeros_like(prm.dt),
                              pair_state=state, reach=reach, staged=False, time=step * prm.dt)
    forces = jit(force_pass, own)
    sharding = None
    if batch_size > 1 and devices is not None and len(devices) > 1:
        if batch_size % len(devices):
            raise ValueError(f"batch_size = {batch_size} members do not split evenly over {len(devices)} devices "
                             "(pad the batch: the driver does)")
        sharding = NamedSharding(Mesh(np.asarray(devices), ("members",)), PartitionSpec("members"))
    return Engine(domain=domain, model=model, max_radius=max_radius, d_max=d_max, skin=skin,
                  max_overlap_fraction=max_overlap_fraction, capacity_factor=capacity_factor,
                  geometry=geometry, batch_size=batch_size, reach=reach,
                  cutoff=cutoff, neighbor_fns=nfns, step=step, run_chunk=chunk,
                  _build=jit(nfns.build, static_argnums=(2, 3)), _forces=forces, member_sharding=sharding)


def even_exponent(n1, n2):
    """n when a superquadric has n1 = n2 = n, an even integer (the fast path of its shape function), else None."""
    if n1 != n2 or n1 != int(n1) or int(n1) % 2:
        return None
    return int(n1)


# -- the one regrowth loop ----------------------------------------------------------------------
@jax.jit
def _stacked(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@functools.partial(jax.jit, static_argnums=1)
def _split(tree, n):
    return [jax.tree.map(lambda x, k=k: x[k], tree) for k in range(n)]


def stack(trees, sharding=None):
    """Member pytrees stacked on a new leading axis (one compiled program for every leaf, not one dispatch
    per leaf: a chunk's host work); with ``sharding`` the axis is placed over its devices (assembled on the
    host: the members may live on different devices)."""
    if sharding is None:
        return _stacked(list(trees))
    return jax.device_put(jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees), sharding)


def unstack(tree, n, sharding=None):
    """The n members of a stacked pytree (one compiled split: 40 spheres x 3 members spent 8.6 of a
    verify's 38 s slicing leaf by leaf)."""
    if sharding is None:
        return _split(tree, n)
    host = jax.tree.map(np.asarray, tree)  # members back on the default device, as single runs have them
    return [jax.tree.map(lambda x, k=k: jnp.asarray(x[k]), host) for k in range(n)]


def _with_buffer_for(sim: SimState, need: int, capacity_factor: float, at_least=None) -> SimState:
    """sim with a superquadric buffer for ``need`` pairs and a margin (ceil(need x factor x 1.25) + 16), at least
    ``at_least`` (a caller's capacity; None: none)."""
    q = int(math.ceil(need * capacity_factor * 1.25)) + 16
    q = q if at_least is None else max(q, int(at_least))
    return replace(sim, neighbors=dataclasses.replace(sim.neighbors, near_capacity=q))


def _strongly_typed(tree):
    """Every leaf strongly typed, as a chunk returns them (a weak-typed leaf, e.g. of particles made from Python
    scalars, would make the next chunk compile again)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype), tree)


def _with_forces(sim: SimState, force, torque, src) -> SimState:
    """sim with these forces and torques and the pair state and statistics, contact counts, largest overlap
    ratio and wall forces of ``src`` (a ForceResult, or the SimState a step left)."""
    return replace(sim, particles=replace(sim.particles, force=force, torque=torque), pair_state=src.pair_state,
                   pair_stats=src.pair_stats, wall_force=src.wall_force, contacts=src.contacts,
                   wall_contacts=src.wall_contacts, max_overlap_ratio=src.max_overlap_ratio)


def forces_by_chunk(engine: Engine, states, params, n_steps: int):
    """``Engine.forces_by_chunk`` of the ``engine.batch_size`` member states (``params``: one Params, or the
    members' stacked as ``advance`` takes them): their forces at their common step from one dt = 0 step of the
    batch's chunk program, the members given common capacities first (``equalise``); each member's its own
    force pass's to the round-off of the vectorised sums. Families without a pair buffer (a superquadric
    batch's buffer is sized by its first pass: ``Engine.initial_state``)."""
    b = engine.batch_size
    if len(states) != b:
        raise ValueError(f"forces_by_chunk: {len(states)} states for an engine built for {b} members")
    if b == 1:
        return [engine.forces_by_chunk(states[0], params, n_steps)]
    if engine.geometry.buffered:
        raise ValueError("forces_by_chunk: a batch of superquadrics takes its first force pass (initial_state)")
    states = [_strongly_typed(s) for s in equalise(engine, states)]
    (step,) = {int(s.step) for s in states}
    prm = replace(params, dt=jnp.zeros_like(params.dt), end_step=jnp.zeros_like(params.end_step) + (step + 1.0))
    out = unstack(engine.run_chunk(stack(states, engine.member_sharding), prm, int(n_steps)), b,
                  engine.member_sharding)
    return [_with_forces(s, o.particles.force, o.particles.torque, o) for s, o in zip(states, out)]


def _capacities(s):
    nb = s.neighbors
    return nb.capacity, nb.candidate_capacity, nb.near_capacity


def equalise(engine: Engine, states):
    """Every member given the largest member's neighbour capacities (a rebuild at its current state)."""
    for _ in range(4):
        caps = tuple(max(c) for c in zip(*(_capacities(s) for s in states)))
        if all(_capacities(s) == caps for s in states):
            return states
        states = [s if _capacities(s) == caps else engine.reallocate(s, grow=1.0, at_least=caps) for s in states]
    raise RuntimeError("batch members did not settle on common neighbour capacities")


def regrowth_loop(run, grow, what):
    """The one regrowth loop of a chunk (one device's B members here, a slab decomposition's devices in
    ``decomposition``): ``run()`` runs the chunk from its start and returns (statuses (B,), results,
    failure), ``failure(m)`` giving (step, particle, last good state) of member m; a member stopped by
    anything but an overflow raises ``SimulationFailure``; else ``grow(statuses, results)`` enlarges what
    overflowed and the chunk is redone. Returns (results, regrowths)."""
    for regrowths in range(MAX_REGROWTHS):
        status, results, failure = run()
        status = np.atleast_1d(status)
        if np.all(status == STATUS_OK):
            return results, regrowths
        bad = np.nonzero((status != STATUS_OK) & (status != STATUS_NEIGHBOR_OVERFLOW))[0]
        if len(bad):
            m = int(bad[0])
            step, particle, state = failure(m)
            raise SimulationFailure(STATUS_TEXT[int(status[m])], step, particle, state, member=m)
        grow(status, results)
    raise RuntimeError(f"{what} kept overflowing after {MAX_REGROWTHS} regrowths")


def advance(engine: Engine, states, params, n_steps: int):
    """(the ``engine.batch_size`` member states ``n_steps`` later, regrowths done): one chunk, the
    capacities regrown and the chunk redone until no member overflows. ``params``: one Params
    (B = 1) or the members' stacked. Raises ``SimulationFailure`` with the failed member's index."""
    b = engine.batch_size
    if len(states) != b:
        raise ValueError(f"advance: {len(states)} states for an engine built for {b} members")

    def run():
        packed = states[0] if b == 1 else stack(equalise(engine, states), engine.member_sharding)
        out = engine.run_chunk(packed, params, int(n_steps))
        raw = [out] if b == 1 else unstack(out, b, engine.member_sharding)
        return np.asarray(out.status), raw, lambda m: (int(raw[m].failed_step), int(raw[m].failed_particle), states[m])

    def grow(status, raw):
        states[:] = [engine.reallocate(s, grow_list=bool(r.neighbors.did_overflow),
                                       grow_near=not bool(r.neighbors.did_overflow))
                     if st == STATUS_NEIGHBOR_OVERFLOW else s for s, st, r in zip(states, status, raw)]

    states = list(states)
    return regrowth_loop(run, grow, "neighbour lists")
