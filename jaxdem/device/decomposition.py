"""One case over several devices: the column cut into z-slabs, each device owning the particles of its slab.

    slabs = slab_decomposition(engine, devices)          # the slab programs of a one-member Engine
    states, regrowths = slabs.advance([state], params, n_steps)   # one global SimState in and out

Why z-slabs: the paper's columns are 13 333 cube edges tall and 60-100 wide, a stream column is a dense
bed at the bottom and a sparse stream above it; slabs cut at count quantiles of the particles' heights
give every device the same number of particles and a halo of two faces of the narrow cross-section
(``benchmarks/decomposition_balance.py`` measures it against x-y columns; benchmarks/RESULTS.md).

Each chunk, on the host: cut the column at count quantiles of the active particles' heights (interior
slabs at least ``halo_width`` + skin thick); ``decompose`` gives every device its owned particles (in its
slab), its halo (the neighbours' owned particles within ``halo_width`` of its faces) and the pairs among
them with their history; the chunk runs as ``lax.scan`` of ``slab_step`` under ``jax.shard_map``;
``compose`` writes each device's owned particles, and the pairs whose lower-id particle it owns, back into
one global SimState (what checkpoints, insertion, analysis and a one-device run see).

A device's slots: owned [0, L), halo from the device below [L, L+H), from the device above [L+H, L+2H).
The slab step is the one step (``step.make_advance``) over the device's ``SlabSpace``: kick and drift
every slot; the halo's new kinematics from their owners (two ``ppermute``s); when any particle on any
device moved more than skin/2 since the last build: particles that left their slab go to the neighbour,
the halo is rebuilt, the pairs among all local slots (halo-halo included, so that a pair's history is on
every device that may own one of its particles next) are listed and keep their history by the particles'
global ids; forces on every local pair (a pair across a face is computed by both devices, in the same
orientation, lower id first, and each keeps the force on the particle it owns); kick; the health check and
the counters reduced over the devices.

The halo width ``cutoff + 3 skin`` is what the history needs: between builds no particle moves more than
skin/2 from its build position, a chunk may start half-way between builds (its first list is built at the
global list's reference positions, so it is the one-device list), and a particle that changes owner takes
all its listed pairs with it.

Overflow of any capacity (owned L, halo H, local pairs and cell-search candidates, superquadric buffer) stops the chunk
like a neighbour overflow on one device: ``advance`` grows what overflowed and redoes the chunk from
the global state. The first forces (``Engine.initial_state``) are computed on one device.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxdem.device._pytree import pytree_dataclass, replace
from jaxdem.device.compiler import jit
from jaxdem.device.engine import regrowth_loop
from jaxdem.device.neighbors import NeighborList, capacity_bucket, pair_keys, remap_by_key
from jaxdem.device.step import SimState, make_advance, running

SPACE = "space"  # the mesh axis the slabs are spread over
OVER_ROWS, OVER_LIST, OVER_NEAR = 0, 1, 2  # which capacity overflowed: owned/halo, local pairs/candidates, buffer


@pytree_dataclass
class Rows:
    """Particles with what travels with them between devices."""

    particles: object  # ParticleState
    gid: jnp.ndarray  # (n,) int32 global index (the particle's slot in the global state)
    wall_tangential: jnp.ndarray  # (n, W, 3 C_w) springs against the walls [m]
    motion: jnp.ndarray  # (n,) surface motion bound of this step [m]


@pytree_dataclass
class SlabState:
    """One device's part of the decomposed state (stacked over devices on a leading axis)."""

    sim: SimState  # over the local slots: owned, halo from below, halo from above
    gid: jnp.ndarray  # (L + 2H,) int32, global index of each slot (n_global: empty)
    send: jnp.ndarray  # (2, H) int32 owned slots whose copies the device below [0] / above [1] holds (L: none)
    bounds: jnp.ndarray  # (2,) this device's slab [lo, hi) in z [m]
    overflow: jnp.ndarray  # (3,) bool, OVER_ROWS, OVER_LIST, OVER_NEAR
    migrated: jnp.ndarray  # () particles that changed device during this chunk (all devices)


@dataclasses.dataclass(frozen=True)
class Capacities:
    """The static buffer sizes of a slab decomposition (each a ``capacity_bucket``): owned rows L and halo
    rows H per face of a device's slab, its pair list and cell-search candidates, and the superquadric buffer
    (0: none)."""
    owned: int  # L
    halo: int  # H, per face
    pairs: int  # local pair list
    candidates: int  # the local build's cell-search candidates
    near: int  # superquadric buffer (0: none)

    def grown(self, which, factor=1.5):
        """These capacities with those that overflowed (``which``: the OVER_* flags) multiplied by ``factor``."""
        g = lambda c: capacity_bucket(math.ceil(c * factor))  # noqa: E731
        return Capacities(owned=g(self.owned) if which[OVER_ROWS] else self.owned,
                          halo=g(self.halo) if which[OVER_ROWS] else self.halo,
                          pairs=g(self.pairs) if which[OVER_LIST] else self.pairs,
                          candidates=g(self.candidates) if which[OVER_LIST] else self.candidates,
                          near=g(self.near) if which[OVER_NEAR] and self.near else self.near)


# -- moving rows between slots and devices ------------------------------------------------------------
def _compact(mask, capacity):
    """(capacity,) indices of the True entries of mask, in order, padded with len(mask); and whether
    there were more than capacity."""
    n = mask.shape[0]
    pos = jnp.cumsum(mask) - 1
    dest = jnp.where(mask & (pos < capacity), pos, capacity)
    idx = jnp.full((capacity + 1,), n, jnp.int32).at[dest].set(jnp.arange(n, dtype=jnp.int32))[:capacity]
    return idx, jnp.sum(mask) > capacity


def _take(rows: Rows, idx, n_global):
    """The rows at idx; an index past the end gives an empty row (inactive, finite values, gid n_global)."""
    n = rows.gid.shape[0]
    real = idx < n
    out = jax.tree.map(lambda x: x[jnp.clip(idx, 0, n - 1)], rows)
    return _emptied(out, real, n_global)


def _emptied(rows: Rows, keep, n_global):
    p = replace(rows.particles, active=rows.particles.active & keep)
    return replace(rows, particles=p, gid=jnp.where(p.active, rows.gid, n_global))


def _concat(*rows):
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *rows)


def _shift(tree, up, n_devices):
    """Every device's ``tree`` sent to the device above (up) or below; the end device gets zeros."""
    perm = [(d, d + 1) for d in range(n_devices - 1)] if up else [(d + 1, d) for d in range(n_devices - 1)]
    return jax.tree.map(lambda x: jax.lax.ppermute(x, SPACE, perm), tree)


def _to_neighbours(owned: Rows, down, up, capacity, n_devices, n_global):
    """The owned rows selected by the masks ``down`` / ``up`` sent to the device below / above (at most
    ``capacity`` each): (indices sent down, indices sent up, rows from below, rows from above, overflow)."""
    down_idx, o1 = _compact(down, capacity)
    up_idx, o2 = _compact(up, capacity)
    template = jax.tree.map(lambda x: x[:1], owned)
    from_below = _received(_shift(_take(owned, up_idx, n_global), True, n_devices), template, n_global)
    from_above = _received(_shift(_take(owned, down_idx, n_global), False, n_devices), template, n_global)
    return down_idx, up_idx, from_below, from_above, o1 | o2


def _received(rows: Rows, template: Rows, n_global):
    """Rows from a neighbour: where none came (zeros, inactive), a copy of a real row, made inactive."""
    act = rows.particles.active
    filled = jax.tree.map(lambda x, t: jnp.where(act.reshape(act.shape + (1,) * (x.ndim - 1)), x, t[0]),
                          rows, template)
    return _emptied(filled, act, n_global)


# -- a device's slab as the step's space ----------------------------------------------------------------
class SlabSpace:
    """The space of one device's slab (``step.OneDevice``'s hooks; ``ctx`` is the device's SlabState): its
    halo given the owners' kinematics after the drift; when any particle on any device moved more than skin/2,
    the migration, the halo rebuilt and the local list listed with the history kept by global ids; the
    counters over its owned particles and the pairs it reports; the overflows, a bad value and the largest
    overlap agreed over every device (one ``pmax``); the failed particle by its global id."""

    def __init__(self, slabs, caps, n_global):
        self.slabs, self.caps, self.n_global = slabs, caps, n_global

    def _owned(self, ctx):
        return jnp.arange(ctx.gid.shape[0]) < self.caps.owned

    def arrange(self, s: SlabState, sim, moved, motion):
        """The owned and halo particles exchanged with the neighbouring slabs, migrated across the slab
        bounds on a rebuild, and this device's neighbour list updated (``OneDevice.arrange``'s contract)."""
        slabs, caps, n_global, L = self.slabs, self.caps, self.n_global, self.caps.owned
        rows = Rows(moved, s.gid, sim.wall_tangential, jnp.zeros(s.gid.shape) if motion is None else motion)
        rows = slabs._exchange(rows, s.send, caps)
        p, nb = rows.particles, sim.neighbors
        need = slabs.engine.neighbor_fns.needs_rebuild(p.position[:L], p.active[:L], nb.reference_position[:L],
                                                       nb.reference_active[:L])
        need = jax.lax.pmax(need, SPACE)
        lo, hi = s.bounds[0], s.bounds[1]

        def rebuild(_):
            owned, o_mig, n_moved = slabs._migrate(rows, lo, hi, caps, n_global)
            new_rows, send, o_halo = slabs._with_halo(owned, lo, hi, caps, n_global)
            nbrs = slabs._local_list(new_rows, new_rows.particles.position, caps, nb.n_builds + 1, n_global)
            nbrs = replace(nbrs, did_overflow=nbrs.did_overflow | nb.did_overflow)
            old_key, new_key = slabs._keys(nb, s.gid, n_global), slabs._keys(nbrs, new_rows.gid, n_global)
            return (new_rows, send, nbrs, remap_by_key(old_key, new_key, sim.tangential),
                    remap_by_key(old_key, new_key, sim.pair_state), o_mig | o_halo, n_moved)

        def keep(_):
            none_moved = jnp.zeros((), s.migrated.dtype)
            return rows, s.send, nb, sim.tangential, sim.pair_state, jnp.asarray(False), none_moved

        rows, send, nbrs, tang, pair_state, over_rows, n_moved = jax.lax.cond(need, rebuild, keep, None)
        s = replace(s, gid=rows.gid, send=send, migrated=s.migrated + n_moved,
                    overflow=s.overflow.at[OVER_ROWS].set(s.overflow[OVER_ROWS] | over_rows))
        return (s, rows.particles, rows.motion if motion is not None else None, rows.wall_tangential, nbrs, tang,
                pair_state, nbrs.did_overflow)

    def counted(self, s: SlabState, nbrs):
        """(pairs, particles) counted by the contact counters: pairs whose first particle is owned, owned particles."""
        return nbrs.i < self.caps.owned, self._owned(s)

    def agree(self, s: SlabState, list_overflow, near_overflow, bad, max_ratio):
        """The overflows, the bad values and the largest overlap ratio agreed over every device (one ``pmax``)."""
        bad = bad & self._owned(s)
        # one reduction per step for what every device must agree on: the overflows, a bad value, the overlap
        local = jnp.stack([s.overflow[OVER_ROWS], list_overflow, s.overflow[OVER_NEAR] | near_overflow,
                           jnp.any(bad)]).astype(jnp.float64)
        flags = jax.lax.pmax(jnp.concatenate([local, max_ratio[None]]), SPACE)
        over = flags[:3] > 0
        return replace(s, overflow=over), jnp.any(over), bad, flags[3] > 0, flags[4]

    def culprit(self, s: SlabState, failed, bad, any_bad, fr, max_ratio):
        """The global id of the particle that stopped the step (-1: none), from the device that holds it."""
        def culprit():  # the particle (global id) that stopped the run, from a device holding it
            at = jnp.where(jnp.any(bad), jnp.argmax(bad), fr.max_overlap_particle)
            mine = jnp.where(any_bad, jnp.any(bad), fr.max_overlap_ratio >= max_ratio)
            return jax.lax.pmin(jnp.where(mine, s.gid[at], self.n_global), SPACE).astype(jnp.int64)
        return jax.lax.cond(failed, culprit, lambda: jnp.asarray(-1, jnp.int64))


# -- the slab programs --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SlabDecomposition:
    """The slab programs of one-member engine ``engine`` over ``devices`` (see the module docstring)."""

    engine: object
    devices: tuple
    halo_width: float  # [m]
    mesh: object
    _programs: dict = dataclasses.field(default_factory=dict, compare=False)
    _caps: list = dataclasses.field(default_factory=list, compare=False)
    last_chunk: dict = dataclasses.field(default_factory=dict, compare=False)  # migrated, capacities

    @property
    def n_devices(self):
        """The number of slabs (one per device)."""
        return len(self.devices)

    @property
    def min_slab(self):
        """The thinnest an interior slab may be [m]: its halo comes from its two neighbours only."""
        return self.halo_width + self.engine.skin

    # ---- the pieces, run inside shard_map on one device's part ------------------------------------
    def _with_halo(self, owned: Rows, lo, hi, caps, n_global):
        """The local rows (owned, halo from below, from above), the send lists and a halo overflow."""
        z, act = owned.particles.position[:, 2], owned.particles.active
        down, up, below, above, over = _to_neighbours(owned, act & (z < lo + self.halo_width),
                                                      act & (z >= hi - self.halo_width), caps.halo, self.n_devices,
                                                      n_global)
        return _concat(owned, below, above), jnp.stack([down, up]), over

    def _exchange(self, rows: Rows, send, caps):
        """The halo slots given their owners' kinematics of this step: position, velocity, orientation,
        angular velocity and surface motion bound packed in one (H, 14) block per face, one ``ppermute`` each."""
        L = caps.owned
        p = rows.particles
        kin = jnp.concatenate([p.position, p.velocity, p.orientation, p.angular_velocity, rows.motion[:, None]],
                              axis=1)
        idx = jnp.clip(send, 0, L - 1)
        below = _shift(kin[idx[1]], True, self.n_devices)
        above = _shift(kin[idx[0]], False, self.n_devices)
        act = p.active[L:, None]
        kin = kin.at[L:].set(jnp.where(act, jnp.concatenate([below, above]), kin[L:]))
        x, v, q, w, motion = kin[:, 0:3], kin[:, 3:6], kin[:, 6:10], kin[:, 10:13], kin[:, 13]
        return replace(rows, particles=replace(p, position=x, velocity=v, orientation=q, angular_velocity=w),
                       motion=motion)

    def _migrate(self, rows: Rows, lo, hi, caps, n_global):
        """Owned rows after the particles that left [lo, hi) went to the neighbours and theirs came in."""
        L, H = caps.owned, caps.halo
        owned = jax.tree.map(lambda x: x[:L], rows)
        z, act = owned.particles.position[:, 2], owned.particles.active
        *_, from_below, from_above, o_sent = _to_neighbours(owned, act & (z < lo), act & (z >= hi), H,
                                                            self.n_devices, n_global)
        cand = _concat(_emptied(owned, (z >= lo) & (z < hi), n_global), from_below, from_above)
        keep, o_kept = _compact(cand.particles.active, L)
        moved = jax.lax.psum(jnp.sum(act & ((z < lo) | (z >= hi))), SPACE)
        return _take(cand, keep, n_global), o_sent | o_kept, moved

    def _local_list(self, rows: Rows, position, caps, n_builds, n_global, reference_active=None):
        """The local pair list (every pair among the local slots within its list distance of ``position``),
        each pair oriented lower global id first."""
        e = self.engine
        act = rows.particles.active
        pi, pj, n_pairs, overflow = e.neighbor_fns.build(position, act, caps.pairs, caps.candidates,
                                                         rows.particles.bounding_radius)
        n = position.shape[0]
        valid = pi < n
        gi, gj = rows.gid[jnp.where(valid, pi, 0)], rows.gid[jnp.where(valid, pj, 0)]
        swap = valid & (gi > gj)
        pi, pj = jnp.where(swap, pj, pi), jnp.where(swap, pi, pj)
        # by global ids: the order the pairs (and so each particle's forces) are summed in does not depend on
        # the slots the slab's rows hold
        order = jnp.argsort(pair_keys(pi, pj, n_global, ids=rows.gid))
        pi, pj = pi[order], pj[order]
        return NeighborList(i=pi, j=pj, n_pairs=n_pairs, reference_position=position,
                            reference_active=act if reference_active is None else reference_active,
                            did_overflow=overflow, n_builds=n_builds, capacity=caps.pairs, candidate_capacity=caps.candidates,
                            near_capacity=caps.near)

    def _keys(self, nbrs, gid, n_global):
        return pair_keys(nbrs.i, nbrs.j, n_global, ids=gid)

    def _slab_step(self, s: SlabState, params, caps, n_global):
        """One step of a device's slab: the one step (``step.make_advance``) over this device's space."""
        e = self.engine
        advance = make_advance(e.domain, e.model, e.geometry, e.max_overlap_fraction, SlabSpace(self, caps, n_global),
                               reach=e.reach)
        out, ctx = advance(s.sim, params, ctx=s)  # the counters are this device's; compose sums them
        return replace(ctx, sim=out)

    def _decompose_local(self, g: SimState, bounds, caps):
        """This device's SlabState from the global state (replicated on every device)."""
        n_global = g.particles.position.shape[0]
        d = jax.lax.axis_index(SPACE)
        lo, hi = bounds[d], bounds[d + 1]
        gp = g.particles
        rows_g = Rows(gp, jnp.arange(n_global, dtype=jnp.int32), g.wall_tangential, jnp.zeros(n_global))
        z = gp.position[:, 2]
        idx, o_owned = _compact(gp.active & (z >= lo) & (z < hi), caps.owned)
        rows, send, o_halo = self._with_halo(_take(rows_g, idx, n_global), lo, hi, caps, n_global)
        at = jnp.clip(rows.gid, 0, n_global - 1)
        real = rows.gid < n_global
        nb = g.neighbors
        # listed at the global list's reference positions: the one-device list, its next build at the same step
        ref = jnp.where(real[:, None], nb.reference_position[at], rows.particles.position)
        nbrs = self._local_list(rows, ref, caps, nb.n_builds, n_global,
                                reference_active=nb.reference_active[at] & real)
        old_key, new_key = pair_keys(nb.i, nb.j, n_global), self._keys(nbrs, rows.gid, n_global)
        sim = replace(g, particles=rows.particles, neighbors=nbrs,
                      tangential=remap_by_key(old_key, new_key, g.tangential),
                      pair_state=remap_by_key(old_key, new_key, g.pair_state), wall_tangential=rows.wall_tangential)
        over = jax.lax.pmax(jnp.stack([o_owned | o_halo, nbrs.did_overflow, jnp.asarray(False)]), SPACE)
        return SlabState(sim=sim, gid=rows.gid, send=send, bounds=jnp.stack([lo, hi]), overflow=over,
                         migrated=jnp.zeros((), jnp.int64))

    def _compose_local(self, s: SlabState, g: SimState, caps):
        """The global state from every device's owned rows and reported pairs, replicated on every device
        (and process)."""
        n_global = g.particles.position.shape[0]
        L = caps.owned
        sim = s.sim
        gid = s.gid[:L]
        act = sim.particles.active[:L]
        dest = jnp.where(act, gid, n_global)

        def gathered(local, base):
            x = jnp.zeros(base.shape, local.dtype if local.dtype != jnp.bool_ else jnp.int32)
            x = jax.lax.psum(x.at[dest].set(local[:L].astype(x.dtype), mode="drop"), SPACE)
            return x.astype(base.dtype)

        held = gathered(jnp.ones(L, jnp.int32), jnp.zeros(n_global, jnp.int32)) > 0

        def merged(local, base):
            m = held.reshape(held.shape + (1,) * (base.ndim - 1))
            return jnp.where(m, gathered(local, base), base)

        particles = jax.tree.map(merged, sim.particles, g.particles)
        nb = sim.neighbors
        n_local = s.gid.shape[0]
        reported = (nb.i < L) & (nb.i < n_local)  # the pair's lower-id particle is owned here
        keep, _ = _compact(reported, nb.capacity)
        kk = jnp.clip(keep, 0, nb.capacity - 1)
        real = keep < nb.capacity
        gi = jnp.where(real, s.gid[jnp.clip(nb.i[kk], 0, n_local - 1)], n_global).astype(jnp.int32)
        gj = jnp.where(real, s.gid[jnp.clip(nb.j[kk], 0, n_local - 1)], n_global).astype(jnp.int32)
        tang = jnp.where(real[:, None], sim.tangential[kk], 0.0)
        pstate = jnp.where(real[:, None], sim.pair_state[kk], 0.0)
        gnb = g.neighbors
        return dict(particles=particles, wall_tangential=merged(sim.wall_tangential, g.wall_tangential),
                    reference_position=merged(nb.reference_position, gnb.reference_position),
                    reference_active=merged(nb.reference_active, gnb.reference_active),
                    n_pairs=jax.lax.psum(jnp.sum(reported), SPACE), n_builds=nb.n_builds,
                    **{k: jax.lax.all_gather(v, SPACE, tiled=True)  # every device (and process) gets the list
                       for k, v in dict(i=gi, j=gj, tangential=tang, pair_state=pstate).items()},
                    scalars={**{k: _REDUCE.get(k, lambda x, _: x)(getattr(sim, k), SPACE) for k in _SCALARS},
                             "pair_stats": self.engine.geometry.reduce_stats(sim.pair_stats, SPACE)})

    # ---- compiled programs ---------------------------------------------------------------------------
    def _program(self, kind, caps, n_global, n_steps=0):
        key = (kind, caps, n_global, n_steps)
        if key in self._programs:
            return self._programs[key]
        mesh, split, whole = self.mesh, P(SPACE), P()
        if kind == "decompose":
            def slab_decompose(g, faces):
                return _stacked(self._decompose_local(g, faces, caps))
            f = jax.shard_map(slab_decompose, mesh=mesh, in_specs=(whole, whole), out_specs=split, check_vma=False)
        elif kind == "compose":
            def slab_compose(s, g):
                return self._compose_local(_unstacked(s), g, caps)
            f = jax.shard_map(slab_compose, mesh=mesh, in_specs=(split, whole), out_specs=whole, check_vma=False)
        else:
            def one(c, prm):
                return jax.lax.cond(running(c.sim, prm), lambda c: self._slab_step(c, prm, caps, n_global),
                                    lambda c: c, c)

            def slab_chunk(s, prm):
                return _stacked(jax.lax.scan(lambda c, _: (one(c, prm), None), _unstacked(s), None,
                                             length=n_steps)[0])
            body = jax.shard_map(slab_chunk, mesh=mesh, in_specs=(split, whole), out_specs=split, check_vma=False)

            def dem_chunk(s, prm):  # the name compilation logs show (host/compilation.CHUNK_NAME)
                return body(s, prm)
            f = dem_chunk
        self._programs[key] = jit(f, self.engine.geometry.xla_default_emitters)  # as the one-device chunk
        return self._programs[key]

    # ---- host ----------------------------------------------------------------------------------------
    def _replicated(self, tree):
        """``tree`` as arrays replicated over the mesh. Over several processes (``jax.distributed``) each
        process holds the same values (every process runs the same deterministic host loop) and gives its
        copy; in one process they are put on the mesh, where the composed state comes back (the same input
        shardings from the first chunk on)."""
        whole = NamedSharding(self.mesh, P())
        if jax.process_count() == 1:
            return jax.device_put(tree, whole)
        return jax.tree.map(lambda x: x if isinstance(x, jax.Array) and x.sharding == whole else
                            jax.make_array_from_process_local_data(whole, np.asarray(x)), tree)

    def bounds(self, position, active):
        """(D + 1,) slab faces of these particles (``slab_faces``)."""
        return slab_faces(position, active, self.n_devices, self.min_slab)

    def _first_capacities(self, g: SimState, faces):
        """Capacities for the whole run, so that a growing stream recompiles rarely: owned for every slot
        of the state (inactive ones included) spread evenly plus 5 %, a halo of at least a dense layer (packing
        fraction 0.64) of the halo width over the cross-section, pairs at least 4.5 per local particle
        (a settled bed of cubes lists ~4.5 within cutoff + skin) and 8 candidates per pair; more where the state has
        more now."""
        e = self.engine
        x = np.asarray(g.particles.position)
        act = np.asarray(g.particles.active)
        z = x[act, 2]
        slab = np.searchsorted(faces, z, side="right") - 1
        owned = np.bincount(slab, minlength=self.n_devices)
        halo = [np.sum((slab == k) & (z >= faces[k + 1] - self.halo_width)) for k in range(self.n_devices)]
        halo += [np.sum((slab == k) & (z < faces[k] + self.halo_width)) for k in range(self.n_devices)]
        f = e.capacity_factor
        n_slots = x.shape[0]
        # slabs cut at count quantiles hold N/D each when cut: 5 % for what crosses a face during a chunk
        L = capacity_bucket(math.ceil(max(owned.max(initial=1) * f, n_slots / self.n_devices * 1.05)) + 8)
        r = float(np.min(np.asarray(g.particles.radius)[act])) if act.any() else float(np.min(g.particles.radius))
        layer = e.domain.lx * e.domain.ly * self.halo_width * 0.64 / (4.0 / 3.0 * math.pi * r ** 3)
        H = capacity_bucket(math.ceil(min(max(max(halo), layer), L) * f) + 8)
        per_particle = max(int(g.neighbors.n_pairs) / max(int(act.sum()), 1), 4.5)
        pairs = capacity_bucket(math.ceil(per_particle * (L + 2 * H) * f) + 16)
        near = g.neighbors.near_capacity
        if near:
            near = capacity_bucket(math.ceil(pairs * max(near / max(g.neighbors.capacity, 1), 0.4)) + 16)
        # a cell search examines >= 6.7 candidates per listed pair (14 cells of edge >= the list reach
        # against half its sphere)
        per_candidates = max(g.neighbors.candidate_capacity / max(int(act.sum()), 1), 8.0 * per_particle)
        candidates = capacity_bucket(math.ceil(per_candidates * (L + 2 * H) * f) + 16)
        return Capacities(owned=L, halo=H, pairs=pairs, candidates=candidates, near=near)

    def decompose(self, g: SimState, caps=None):
        """(stacked SlabState, capacities, ``held``) of the global state ``g``, capacities grown until it fits;
        ``held``: ``g`` as the programs take it (on the mesh, its pair list padded to the composed size), for
        ``compose``."""
        faces = self.bounds(g.particles.position, g.particles.active)
        caps = caps or (self._caps[0] if self._caps else self._first_capacities(g, faces))
        n_global = g.particles.position.shape[0]
        faces = self._replicated(jnp.asarray(faces))
        for _ in range(20):
            held = self._replicated(_padded_list(g, self.n_devices * caps.pairs, n_global))
            s = self._program("decompose", caps, n_global)(held, faces)
            over = _first(s.overflow)
            if not over.any():
                return s, caps, held
            caps = caps.grown(over)
        raise RuntimeError("slab decomposition: capacities kept overflowing")

    def compose(self, s: SlabState, held: SimState, caps) -> SimState:
        """The global state after the chunk ``s``, from ``held`` (``decompose``'s, with the same caps)."""
        out = self._program("compose", caps, held.particles.position.shape[0])(s, held)
        sc = out["scalars"]
        nbrs = NeighborList(i=out["i"], j=out["j"], n_pairs=out["n_pairs"],
                            reference_position=out["reference_position"], reference_active=out["reference_active"],
                            did_overflow=jnp.asarray(False), n_builds=out["n_builds"],
                            capacity=int(out["i"].shape[0]), candidate_capacity=held.neighbors.candidate_capacity,
                            near_capacity=held.neighbors.near_capacity)
        return replace(held, particles=out["particles"], neighbors=nbrs, tangential=out["tangential"],
                       pair_state=out["pair_state"], wall_tangential=out["wall_tangential"], **sc)

    def advance(self, states, params, n_steps):
        """([the one member n_steps later], regrowths): decompose, the chunk, compose; a capacity that
        overflowed is grown and the chunk redone from the global state (``engine.regrowth_loop``)."""
        (g,) = states
        caps = None

        def run():
            nonlocal caps
            s, caps, held = self.decompose(g, caps)
            out = self._program("chunk", caps, g.particles.position.shape[0], int(n_steps))(s, self._replicated(params))
            return (int(_first(out.sim.status)), (out, held, caps),
                    lambda m: (int(_first(out.sim.failed_step)), int(_first(out.sim.failed_particle)), g))

        def grow(status, results):
            nonlocal caps
            caps = caps.grown(_first(results[0].overflow))

        (out, held, caps), regrowths = regrowth_loop(run, grow, "slab decomposition: capacities")
        self._caps[:] = [caps]
        self.last_chunk.update(migrated=int(_first(out.migrated)), capacities=caps)
        return [self.compose(out, held, caps)], regrowths


_REDUCE = {"contacts": jax.lax.psum, "wall_contacts": jax.lax.psum, "wall_force": jax.lax.psum}
_SCALARS = ("step", "contacts", "wall_contacts", "max_overlap_ratio", "status", "failed_step", "failed_particle",
            "wall_force")


def _padded_list(g: SimState, capacity, n_global):
    """``g`` with its pair list (and pair history) padded with empty slots to ``capacity``, the size of
    a composed list (every slab's pairs gathered): the first chunk's global state then has the shapes
    every later one has, and decompose / compose compile once instead of again at the second chunk."""
    nb = g.neighbors
    extra = capacity - nb.capacity
    if extra <= 0:
        return g
    pad = lambda x, fill: jnp.concatenate([x, jnp.full((extra,) + x.shape[1:], fill, x.dtype)])  # noqa: E731
    nbrs = dataclasses.replace(nb, i=pad(nb.i, n_global), j=pad(nb.j, n_global), capacity=capacity)
    return replace(g, neighbors=nbrs, tangential=pad(g.tangential, 0.0), pair_state=pad(g.pair_state, 0.0))


def _first(x):
    """The first device's value of a per-device array (read from this process's own devices)."""
    return np.asarray(x.addressable_shards[0].data)[0]


def _stacked(tree):
    return jax.tree.map(lambda x: x[None], tree)


def _unstacked(tree):
    return jax.tree.map(lambda x: x[0], tree)


def halo_width_of(engine):
    """The halo a slab needs [m]: cutoff + 3 skin (the module docstring says why)."""
    return engine.cutoff + 3.0 * engine.skin


def slab_faces(position, active, n_devices, min_slab):
    """(D + 1,) faces of D slabs: count quantiles of the active particles' heights, the interior slabs at
    least ``min_slab`` thick (pushed up where the particles are denser), the outer faces at -inf and +inf."""
    z = np.sort(np.asarray(position)[np.asarray(active), 2])
    faces = [-np.inf]
    for k in range(1, n_devices):
        q = z[min(len(z) - 1, (k * len(z)) // n_devices)] if len(z) else 0.0
        faces.append(q if k == 1 else max(q, faces[-1] + min_slab))
    return np.asarray(faces + [np.inf])


def slab_decomposition(engine, devices) -> SlabDecomposition:
    """The slab programs of ``engine`` (one member, plates at the bottom and the top) over ``devices``."""
    if engine.batch_size != 1:
        raise ValueError("a spatial decomposition runs one member; spread a sweep's members with member devices")
    if engine.domain.periodic_z:
        raise ValueError("the slab decomposition cuts the column in z; a box periodic in z is not supported")
    devices = tuple(devices)
    return SlabDecomposition(engine=engine, devices=devices, halo_width=halo_width_of(engine),
                             mesh=Mesh(np.asarray(devices), (SPACE,)))
