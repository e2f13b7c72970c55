"""Neighbour search on sorted cells, in the style of ``jax_md.partition``.

``neighbor_list(domain, cutoff, skin)`` returns functions ``allocate`` (host:
measures the capacities it needs) and ``update`` (jittable, static shapes).
The list is a compacted *half* pair list: ``i[p] < j[p]`` for every pair of
active particles closer than ``cutoff + skin``, each pair once, grouped by the particle whose
cell search found it (in particle order: locality for the force pass), padded with i = j = N up
to a static ``capacity``. Only listed pairs cost force work.

Why not a dense cell grid: the paper's columns are 13 333 cube edges tall and
mostly empty, so a grid over the full height would cost memory in proportion
to empty space. Here each active particle gets an integer cell key
(cz * ncy + cy) * ncx + cx, the particles are sorted by key and the cells
around a particle (its own and the 13 ahead of it: each pair is found from one side)
are found by binary search in the sorted keys; the particles of those cells are the
build's candidates, laid end to end in a buffer of ``candidate_capacity`` slots.
Memory is O(N * 14 + candidate_capacity) whatever the height of the domain.

Overflow: more candidates than ``candidate_capacity``, or more pairs than ``capacity``,
sets ``did_overflow``; the host must then
reallocate (larger capacities) and redo the work. Nothing is silently lost.

Capacities that are grown after an overflow (``engine.Engine.reallocate``) and a stream run's
capacities take values on a geometric ladder (``capacity_bucket``), so a growing run recompiles only
when its needs cross a rung and runs whose needs differ a little share one compiled step. The first
measured allocation keeps exactly ``capacity_factor``'s margin (every slot costs work on every step).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.device._batch import any_over
from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.compiler import jit
from jaxdem.device.domain import Domain
from jaxdem.device.small_vectors import dot


BUCKETS_PER_DOUBLING = 8


def capacity_bucket(n) -> int:
    """The smallest capacity ceil(2^(k / 8)), k = 0, 1, 2, ... (1, 2, ..., 16, 18, 20, 21, 23, 25, 27, 30,
    32, 35, 39, ...) that holds n. Every capacity is static in the compiled step: on this ladder runs
    whose needs differ by a few per cent compile (and find in the persistent cache) the same step, a
    growing run recompiles only when its need crosses a rung, and at most 9 % of the slots (every slot
    costs work on every step) are margin beyond what was asked for."""
    n = max(1, int(n))
    k = max(0, math.floor(BUCKETS_PER_DOUBLING * math.log2(n)) - 1)
    while math.ceil(2.0 ** (k / BUCKETS_PER_DOUBLING)) < n:
        k += 1
    return int(math.ceil(2.0 ** (k / BUCKETS_PER_DOUBLING)))


@pytree_dataclass(static=("capacity", "candidate_capacity", "near_capacity"))
class NeighborList:
    """A padded list of candidate pairs (i < j; padding i = j = N) within cutoff + skin at the last build, the
    positions of that build (a rebuild follows a displacement of skin / 2 [m]) and the static capacities
    (pairs, the cell search's candidates, superquadric buffer) that fix the compiled shapes."""
    i: jax.Array  # (capacity,) int32, first particle of each pair, padded with N
    j: jax.Array  # (capacity,) int32, second particle (j > i), padded with N
    n_pairs: jax.Array  # () int, pairs found at the last build (may exceed capacity on overflow)
    reference_position: jax.Array  # (N, 3) positions at the last build
    reference_active: jax.Array  # (N,) active mask at the last build
    did_overflow: jax.Array  # () bool
    n_builds: jax.Array  # () int, builds since allocation
    capacity: int
    candidate_capacity: int  # the cell search's candidate pairs (particles in each particle's stencil cells, summed)
    near_capacity: int = 0  # superquadric pairs in range and not retired solved per step (0: all listed)


@dataclasses.dataclass(frozen=True)
class NeighborFns:
    """The neighbour-list functions of a domain and cutoff (``neighbor_list``, ``all_pairs_list``):
    ``allocate`` (host: measures capacities), ``update`` (jitted: rebuild when needed), ``build`` and
    ``needs_rebuild``; ``cutoff`` and ``skin`` [m]."""
    allocate: Callable
    update: Callable
    build: Callable
    needs_rebuild: Callable  # (position, active, reference_position, reference_active) -> bool
    cutoff: float
    skin: float
    candidates_per_particle: Callable  # (number density [1/m^3]) -> candidates a build examines per particle


def _offsets(n_cells):
    """Distinct periodic cell offsets among -1, 0, 1 for a row of n_cells cells."""
    return sorted({(o % n_cells) for o in (-1, 0, 1)}) if n_cells < 3 else [-1, 0, 1]


def neighbor_list(domain: Domain, cutoff: float, skin: float, pair_reach: float | None = None) -> NeighborFns:
    """Build the neighbour functions for interaction range ``cutoff`` [m] and Verlet ``skin`` [m].

    Cells have the edge cutoff + skin (the largest pair's list distance). pair_reach [m]: how far beyond
    touching bounding spheres two bodies interact (the force model's reach); given it, the functions
    take the bounding radii (``radius``) and list a pair within r_i + r_j + pair_reach + skin, each pair
    its own distance (with particles of several sizes the uniform cutoff + skin listed ~20x the pairs
    that can interact: benchmarks/bench_polydisperse.py); without it or them, every pair within
    cutoff + skin."""
    r_list = cutoff + skin
    ncx = max(1, int(math.floor(domain.lx / r_list)))
    ncy = max(1, int(math.floor(domain.ly / r_list)))
    wx, wy = domain.lx / ncx, domain.ly / ncy
    wz = r_list
    ncz = max(1, int(math.floor(domain.height / wz))) if domain.periodic_z else None
    if domain.periodic_z:
        wz = domain.height / ncz
    dxs, dys = _offsets(ncx), _offsets(ncy)
    dzs = _offsets(ncz) if domain.periodic_z else [-1, 0, 1]
    full = [(dx, dy, dz) for dz in dzs for dy in dys for dx in dxs]
    # Half stencil: the own cell (pairs j > i) and the 13 cells "ahead" of it, each other
    # pair found once from one side. Needs >= 3 distinct cells along every periodic axis
    # (else +1 and -1 are the same cell); otherwise the full stencil with j > i.
    half = ncx >= 3 and ncy >= 3 and (not domain.periodic_z or ncz >= 3)
    if half:
        full = [(0, 0, 0)] + [o for o in full if (o[2], o[1], o[0]) > (0, 0, 0)]
    else:
        full = [(0, 0, 0)] + [o for o in full if o != (0, 0, 0)]
    stencil = np.array(full, dtype=np.int64)
    n_stencil = len(full)
    sentinel = np.iinfo(np.int64).max

    def cell_coords(position):
        cx = jnp.clip(jnp.floor(position[:, 0] / wx).astype(jnp.int64), 0, ncx - 1)
        cy = jnp.clip(jnp.floor(position[:, 1] / wy).astype(jnp.int64), 0, ncy - 1)
        cz = jnp.floor((position[:, 2] - domain.z_bottom) / wz).astype(jnp.int64)
        if domain.periodic_z:
            cz = jnp.clip(cz, 0, ncz - 1)
        return cx, cy, cz

    def key_of(cx, cy, cz):
        return (cz * ncy + cy) * ncx + cx

    def stencil_cells(position, active):
        """(order, start, count): the particles sorted by cell key, and for each (particle, stencil cell)
        entry, (N S,) particle-major, the cell's first position in that order and its particle count (0 for an
        inactive particle)."""
        n = position.shape[0]
        cx, cy, cz = cell_coords(position)
        key = jnp.where(active, key_of(cx, cy, cz), sentinel)
        order = jnp.argsort(key).astype(jnp.int32)
        sorted_key = key[order]
        st = jnp.asarray(stencil)
        ncz_ = cz[:, None] + st[None, :, 2]
        if domain.periodic_z:
            ncz_ = ncz_ % ncz
        nkey = key_of((cx[:, None] + st[None, :, 0]) % ncx, (cy[:, None] + st[None, :, 1]) % ncy, ncz_)
        nkey = jnp.where(active[:, None], nkey, sentinel - 1)
        start = jnp.searchsorted(sorted_key, nkey, side="left")
        count = jnp.where(active[:, None], jnp.searchsorted(sorted_key, nkey, side="right") - start, 0)
        return order, start.reshape(-1), count.reshape(-1)

    def candidates(position, active, candidate_capacity):
        """The cell search's candidate pairs as flat (candidate_capacity,) arrays: ``row`` (the particle whose
        stencil holds the candidate), ``cand`` (the other particle), ``own`` (found in the row's own cell),
        ``valid`` (a real candidate, not padding), and whether the candidates outnumbered the slots.

        Ragged, not padded per cell: the particles in the S stencil cells of every particle
        (``stencil_cells``) are laid end to end, row by row; slot t belongs to the (row, cell) entry whose
        range of slots holds it (a cumulative sum of marks at the entries' first slots) and is the k-th
        particle of that cell. So a build examines the particles near each particle (~17 per particle for
        spheres at a solid fraction of 0.3), not S times the fullest cell's count (~126 there)."""
        n = position.shape[0]
        order, start, count = stencil_cells(position, active)
        ends = jnp.cumsum(count)
        total = ends[-1]
        first = ends - count  # each (row, cell) entry's first slot; empty entries share the next one's
        marks = jnp.zeros(candidate_capacity + 1, jnp.int32).at[first].add(1, mode="drop")
        entry = jnp.minimum(jnp.cumsum(marks)[:candidate_capacity] - 1, n * n_stencil - 1)
        slot = jnp.arange(candidate_capacity)
        k = slot - first[entry]
        cand = order[jnp.clip(start[entry] + k, 0, n - 1)]
        row = (entry // n_stencil).astype(jnp.int32)
        return row, cand, entry % n_stencil == 0, slot < total, total > candidate_capacity

    def candidate_count(position, active):
        """The candidates a build examines at these positions (what ``candidate_capacity`` must hold)."""
        return jnp.sum(stencil_cells(position, active)[2])

    def build(position, active, capacity, candidate_capacity, radius=None):
        """Fresh pair list (jittable); returns (i, j, n_pairs, overflow). radius: the bounding radii (N,).
        The pairs come grouped by the particle whose cell search found them, in particle order."""
        n = position.shape[0]
        row, cand, own, valid, cand_overflow = candidates(position, active, candidate_capacity)
        d = domain.displacement(position[row], position[cand])
        dist2 = dot(d, d)  # written out: XLA's CPU reduce over 3 is a slower library kernel
        if radius is None or pair_reach is None:
            close = dist2 < r_list**2
        else:
            close = dist2 < ((radius[row] + radius[cand]) + pair_reach + skin) ** 2
        once = (cand > row) if not half else ((cand > row) | ~own)  # each pair from one side
        mask = valid & once & close
        pos = jnp.cumsum(mask) - 1
        n_pairs = jnp.sum(mask)
        dest = jnp.where(mask & (pos < capacity), pos, capacity)
        pi = jnp.full((capacity + 1,), n, dtype=jnp.int32).at[dest].set(jnp.minimum(row, cand))
        pj = jnp.full((capacity + 1,), n, dtype=jnp.int32).at[dest].set(jnp.maximum(row, cand))
        return pi[:capacity], pj[:capacity], n_pairs, cand_overflow | (n_pairs > capacity)

    def needs_rebuild(position, active, reference_position, reference_active):
        """True when a particle moved more than skin/2 since the reference positions or the active set changed."""
        d = domain.displacement(reference_position, position)
        moved = jnp.max(jnp.where(active, dot(d, d), 0.0), initial=0.0)
        return (moved > (0.5 * skin) ** 2) | jnp.any(active != reference_active)

    def update(position, active, nbrs: NeighborList, force=False, batch_axis=None, radius=None, history=()):
        """Rebuild if any particle moved more than skin/2 (or the active set changed).

        Returns (new list, rebuilt flag, history): ``history``, per-pair arrays of ``nbrs``'s slots, carried
        to the new list's slots on a rebuild (``remap_pair_history``; in the rebuild's branch, so a step
        that does not rebuild passes them through untouched). Static shapes; jittable. batch_axis: the vmap
        axis name of an ensemble (every member rebuilds when one must).
        """
        def rebuild(_):
            pi, pj, n_pairs, overflow = build(position, active, nbrs.capacity, nbrs.candidate_capacity, radius)
            new = dataclasses.replace(
                nbrs, i=pi, j=pj, n_pairs=n_pairs, reference_position=position, reference_active=active,
                did_overflow=nbrs.did_overflow | overflow, n_builds=nbrs.n_builds + 1)
            return new, tuple(remap_pair_history(nbrs, new, h) for h in history)

        moved = needs_rebuild(position, active, nbrs.reference_position, nbrs.reference_active)
        do = any_over(moved | force, batch_axis)
        new, carried = jax.lax.cond(do, rebuild, lambda _: (nbrs, tuple(history)), None)
        return new, do, carried

    _count_candidates = jit(candidate_count)
    _build_jit = jit(build, static_argnums=(2, 3))

    def allocate(position, active, capacity_factor=1.25, min_pairs=16, min_candidates=16, capacity=None,
                 candidate_capacity=None, radius=None):
        """Host: measure the capacities this configuration needs (times a margin) and build.

        capacity, candidate_capacity: use these instead (too small ones flag overflow).
        """
        position = jnp.asarray(position)
        active = jnp.asarray(active, dtype=bool)
        if candidate_capacity is None:
            need = int(_count_candidates(position, active))
            candidate_capacity = max(min_candidates, int(math.ceil(need * capacity_factor)) + 16)
        if capacity is None:
            _, _, n_pairs, _ = _build_jit(position, active, 1, candidate_capacity, radius)
            capacity = max(min_pairs, int(math.ceil(int(n_pairs) * capacity_factor)) + 8)
        pi, pj, n_pairs, overflow = _build_jit(position, active, capacity, candidate_capacity, radius)
        return NeighborList(i=pi, j=pj, n_pairs=n_pairs, reference_position=position, reference_active=active,
                            did_overflow=overflow, n_builds=jnp.asarray(1),
                            capacity=capacity, candidate_capacity=candidate_capacity)

    def candidates_per_particle(number_density):
        """Candidates a build examines per particle in a bed of ``number_density`` [1/m^3]: the particles of its
        stencil cells (host estimate for sizing ``candidate_capacity``)."""
        return n_stencil * wx * wy * wz * number_density

    return NeighborFns(allocate=allocate, update=update, build=build, needs_rebuild=needs_rebuild, cutoff=cutoff,
                       skin=skin, candidates_per_particle=candidates_per_particle)


def all_pairs_list(domain: Domain, cutoff: float, skin: float) -> NeighborFns:
    """The neighbour functions of a few bodies (a colliding pair, a small cluster): every pair i < j of
    the N slots listed in a fixed slot, N (N - 1) / 2 in all, a pair with an inactive member padded with
    i = j = N. Nothing is ever rebuilt (a pair keeps its slot, so its history needs no remap), and the
    compiled step holds no cell search, sort or rebuild branch: what makes a differentiated rollout of
    two bodies compile in a fraction of the time. The forces are those of the cell list's (it lists a
    subset of these pairs; the others are beyond every law's range)."""

    def build(position, active, capacity, candidate_capacity, radius=None):
        n = position.shape[0]
        a, b = np.triu_indices(n, 1)
        if not len(a):  # one body: one empty slot (a list is never empty)
            a, b = np.array([n]), np.array([n])
            return jnp.asarray(a, jnp.int32), jnp.asarray(b, jnp.int32), jnp.asarray(0), jnp.asarray(False)
        both = active[a] & active[b]
        pi = jnp.where(both, jnp.asarray(a, jnp.int32), n).astype(jnp.int32)
        pj = jnp.where(both, jnp.asarray(b, jnp.int32), n).astype(jnp.int32)
        return pi, pj, jnp.sum(both), jnp.asarray(False)

    def needs_rebuild(position, active, reference_position, reference_active):
        return jnp.asarray(False)

    def update(position, active, nbrs: NeighborList, force=False, batch_axis=None, radius=None, history=()):
        pi, pj, n_pairs, _ = build(position, active, nbrs.capacity, nbrs.candidate_capacity)
        return (dataclasses.replace(nbrs, i=pi, j=pj, n_pairs=n_pairs, reference_active=active), jnp.asarray(False),
                tuple(history))

    def allocate(position, active, capacity_factor=1.25, min_pairs=16, min_candidates=16, capacity=None,
                 candidate_capacity=None, radius=None):
        position = jnp.asarray(position)
        active = jnp.asarray(active, dtype=bool)
        n = position.shape[0]
        pi, pj, n_pairs, overflow = build(position, active, 0, 0)
        return NeighborList(i=pi, j=pj, n_pairs=n_pairs, reference_position=position, reference_active=active,
                            did_overflow=overflow, n_builds=jnp.asarray(1), capacity=max(1, n * (n - 1) // 2),
                            candidate_capacity=1)

    return NeighborFns(allocate=allocate, update=update, build=build, needs_rebuild=needs_rebuild, cutoff=cutoff,
                       skin=skin, candidates_per_particle=lambda number_density: 1.0)


def remap_pair_history(old: NeighborList, new: NeighborList, history, fill=0.0):
    """Carry per-pair history (P_old, ...) over to a new list's slots (P_new, ...).

    A pair keeps its history when (i, j) is in both lists; new pairs start from
    ``fill``. Works for different capacities (sort + binary search on i N + j).
    """
    n = old.reference_position.shape[0]
    return remap_by_key(pair_keys(old.i, old.j, n), pair_keys(new.i, new.j, n), history, fill)


NO_PAIR = np.iinfo(np.int64).max  # the key of an empty pair slot


def pair_keys(i, j, n, ids=None):
    """(P,) int64 key i N + j of each listed pair (NO_PAIR for padding, i = n); ``ids``: the particles'
    identities to key by instead of their indices (``ids[i] n + ids[j]``, n their count)."""
    valid = i < (n if ids is None else ids.shape[0])
    if ids is not None:
        i, j = ids[jnp.where(valid, i, 0)], ids[jnp.where(valid, j, 0)]
    return jnp.where(valid, i.astype(jnp.int64) * n + j, NO_PAIR)


def remap_by_key(old_key, new_key, history, fill=0.0):
    """history (P_old, ...) of the pairs keyed ``old_key`` given to the pairs keyed ``new_key`` (P_new,):
    a pair in both keeps its history, the others get ``fill``."""
    order = jnp.argsort(old_key)
    sorted_key = old_key[order]
    at = jnp.clip(jnp.searchsorted(sorted_key, new_key), 0, old_key.shape[0] - 1)
    found = (sorted_key[at] == new_key) & (new_key != NO_PAIR)
    gathered = history[order[at]]
    mask = found.reshape(found.shape + (1,) * (history.ndim - 1))
    return jnp.where(mask, gathered, fill)
