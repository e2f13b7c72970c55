"""A case's starting point on the host: its Params, its particles at t = 0 (at-once placement or the
stream's parked slots), the capacities its first neighbour list is allocated with, its stream insertion.

case -> Material, Params (time step, gravity, last step) -> particles (insertion) -> engine.initial_state.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.device._pytree import replace
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material
from jaxdem.device.neighbors import capacity_bucket
from jaxdem.device.shapes.sphere import make_spheres
from jaxdem.device.shapes.superquadric import make_superquadrics
from jaxdem.host.case_engine import domain_of
from jaxdem.host.config import (
    clump_geometry_of,
    factory_of,
    insertion_top_of,
    nominal_radii_of,
    particle_mass_of,
    particle_radii,
    particle_volume_of,
    size_distribution_of,
    sphere_species,
    species_views,
    stream_interval_of,
    time_step_of,
)
from jaxdem.host.insertion import Body, StreamInsertion, initial_velocities, place_particles


def material_of(case) -> Material:
    """The case's [material] (with [[species]]: the walls' and the species' defaults)."""
    return Material(**case["material"])


def params_of(case):
    """The case's Params: one material per species (a particle's material id is its species id), the walls'
    [material]; its run stops at its last step (``[run] duration`` / dt, rounded up to a step)."""
    return make_params([Material(**v["material"]) for v in species_views(case)], dt=time_step_of(case),
                       gravity=case["domain"]["gravity"], wall=material_of(case), end_step=case.resolved.steps)


def steps_of(case):
    """(number of chunks, steps per chunk): the chunks covering the run's steps (the last one may stop
    before its end: ``case.resolved.steps``)."""
    return case.resolved.chunks, case["run"]["chunk_steps"]


def particle_species_of(case):
    """(N,) species id of each slot (the index of its [[species]] table; 0 without species): each species'
    count from its number fraction (largest remainders), in an order shuffled with the run's seed, so that a
    stream inserts the blend batch by batch."""
    views, n = species_views(case), case["particles"]["count"]
    if len(views) == 1:
        return np.zeros(n, np.int32)
    want = np.array([v.number_fraction for v in views]) * n
    counts = np.floor(want).astype(int)
    counts[np.argsort(counts - want, kind="stable")[: n - counts.sum()]] += 1
    ids = np.repeat(np.arange(len(views), dtype=np.int32), counts)
    return np.random.default_rng([case["run"]["seed"], 3]).permutation(ids)


def particle_scales_of(case):
    """Per-slot factors [-] that scale each slot's species shape to its particle's size, drawn from the
    species' size distribution with the run's seed (a stream's slots get theirs at t = 0 and keep them);
    None for one size of one species. The sizes are the volume-equivalent diameters 2 r_eq x scale."""
    views, n = species_views(case), case["particles"]["count"]
    if len(views) == 1:
        if case["particles"]["size_distribution"] == "mono":
            return None
        rng = np.random.default_rng([case["run"]["seed"], 2])  # apart from the placement's stream of numbers
        sizes = size_distribution_of(case).sample(n, rng)
        return sizes / (2.0 * nominal_radii_of(case)[0])
    sid, scale = particle_species_of(case), np.ones(n)
    for s, v in enumerate(views):
        mine = sid == s
        rng = np.random.default_rng([case["run"]["seed"], 2, s])
        scale[mine] = size_distribution_of(v).sample(int(mine.sum()), rng) / (2.0 * nominal_radii_of(v)[0])
    return scale


def _of_slots(sid, values):
    """A per-species value (one per ``species_views``) for each slot of species ids ``sid``."""
    return np.asarray(values)[sid]


def particle_sizes_of(case):
    """The volume-equivalent diameters [m] of the case's particles, slot by slot."""
    scale = particle_scales_of(case)
    d = _of_slots(particle_species_of(case), [2.0 * nominal_radii_of(v)[0] for v in species_views(case)])
    return d if scale is None else d * scale


def body_of(case, scale=None) -> Body:
    """Placement geometry of the case's particles: bounding radius and, for non-spheres, the box; one
    row per particle when ``scale`` (``particle_scales_of``) is given."""
    p = case["particles"]
    if scale is None:
        r_bound = particle_radii(case)[1]
        if p["shape"] == "sphere":
            return Body(r_bound)
        return Body(r_bound, (0.5 * p["edge"],) * 3 if p["shape"] == "clump" else (p["a"], p["b"], p["c"]))
    views, sid = species_views(case), particle_species_of(case)
    r_bound = _of_slots(sid, [nominal_radii_of(v)[1] for v in views]) * scale
    if p["shape"] == "sphere":
        return Body(r_bound)
    return Body(r_bound, _of_slots(sid, [[v["particles"][k] for k in "abc"] for v in views]) * scale[:, None])


def _make_particles(case, pos, vel=None, orientation=None, active=None, scale=None):
    p = case["particles"]
    views = species_views(case)
    slots = particle_species_of(case)  # 0 everywhere without species
    if len(views) == 1:
        rho, sid = case["material"]["density"], None
    else:
        rho, sid = _of_slots(slots, [v["material"]["density"] for v in views]), slots
    s = 1.0 if scale is None else scale
    if p["shape"] == "sphere":
        return make_spheres(pos, _of_slots(slots, [nominal_radii_of(v)[0] for v in views]) * s, rho, velocity=vel,
                            active=active, material_id=sid)
    if p["shape"] == "clump":
        return clump_geometry_of(p).particles(pos, rho, velocity=vel, orientation=orientation, active=active)
    shape = _of_slots(slots, [[v["particles"][k] for k in ("a", "b", "c", "n1", "n2")] for v in views])
    if scale is not None:
        shape = np.column_stack([shape[:, :3] * scale[:, None], shape[:, 3:]])
    quadrics = make_superquadrics(pos, shape, rho, velocity=vel, orientation=orientation, active=active,
                                  material_id=sid)
    spheres = _of_slots(slots, [sphere_species(v) for v in views]) if len(views) > 1 else None
    if spheres is None or not spheres.any():
        return quadrics
    # a species of spheres (a = b = c, n1 = n2 = 2) is made of spheres: the family takes them (sphere pairs on the
    # sphere geometry, the same forces as sphere-shaped superquadrics at a fraction of the cost)
    balls = make_spheres(pos, shape[:, 0], rho, velocity=vel, active=active, material_id=sid)
    return jax.tree.map(lambda q, b: jnp.where(spheres.reshape((-1,) + (1,) * (q.ndim - 1)), b, q), quadrics, balls)


def initial_particles(case):
    """The particle state at t = 0.

    at_once: random overlap-free positions (true shape) in [z_min, z_max], random
    orientations, Eq. 15 velocities. stream: all ``count`` slots allocated and
    inactive (parked in the factory); ``stream_of`` activates them batch by batch.
    """
    rng = np.random.default_rng(case["run"]["seed"])
    ins, n = case["insertion"], case["particles"]["count"]
    dom = domain_of(case)
    scale = particle_scales_of(case)
    if ins["kind"] == "stream":
        lo, hi = factory_of(case)
        pos = np.column_stack([np.full(n, 0.5 * dom.lx), np.full(n, 0.5 * dom.ly), np.full(n, 0.5 * (lo + hi))])
        return _make_particles(case, pos, active=np.zeros(n, bool), scale=scale)
    pos, q = place_particles(dom, n, body_of(case, scale), ins["z_min"], insertion_top_of(case), rng)
    vel = initial_velocities(n, ins["v_ad"], ins["v_vf"], rng)
    return _make_particles(case, pos, vel, q, scale=scale)


def stream_of(case) -> StreamInsertion | None:
    """The case's stream insertion (None for at-once insertion)."""
    ins = case["insertion"]
    if ins["kind"] != "stream":
        return None
    lo, hi = factory_of(case)
    scale = particle_scales_of(case)
    views = species_views(case)
    masses = None if scale is None else _of_slots(
        particle_species_of(case), [v["material"]["density"] * nominal_volume_of(v) for v in views]) * scale**3
    return StreamInsertion(domain_of(case), body_of(case, scale), 0.5 * (lo + hi), hi - lo, ins["mass_flow_rate"],
                           particle_mass_of(case), stream_interval_of(case)[0], case["particles"]["count"],
                           ins["v_ad"], ins["v_vf"], slot_masses=masses)


def nominal_volume_of(case):
    """Volume [m^3] of the case's shape as given (a particle of scale s has s^3 of it)."""
    return 4.0 / 3.0 * math.pi * nominal_radii_of(case)[0] ** 3


BED_FRACTION_FOR_CAPACITY = 0.3  # solid fraction of the bed the first allocation is sized for


def pair_capacity_of(case):
    """Pair-list slots for a bed of all ``count`` particles at a solid fraction of 0.3 (a loose,
    cohesive bed): half the neighbours within the list reach (``listed_pairs_per_particle``). Denser
    beds overflow the list, which is then grown (and the step recompiled) a few times; every slot
    costs work each step, so sizing for the densest bed would slow loose beds down."""
    per_particle = listed_pairs_per_particle(case, BED_FRACTION_FOR_CAPACITY)
    return capacity_bucket(int(math.ceil(case["particles"]["count"] * per_particle
                                         * case["neighbors"]["capacity_factor"])) + 64)


SIZES_FOR_ESTIMATES = 1024  # sizes drawn (with a fixed seed: every run seed gets the same capacities) to average over


def listed_pairs_per_particle(case, solid_fraction):
    """Pairs listed per particle in a random bed at ``solid_fraction``: half the particles within each pair's
    list distance. One size: 0.5 phi (L / r)^3 (L the list reach, r the radius); sizes: each pair its own
    distance d_ij = r_i + r_j + c (bounding radii, c = list reach - 2 x the largest bounding radius), so
    0.5 phi E[d_ij^3] / E[r^3] over independent draws (r: volume-equivalent radii)."""
    r = particle_radii(case)[0]
    views = species_views(case)
    if len(views) == 1 and case["particles"]["size_distribution"] == "mono":
        return 0.5 * solid_fraction * (case.resolved.list_reach / r) ** 3
    rng = np.random.default_rng(0)
    counts = [SIZES_FOR_ESTIMATES] if len(views) == 1 else rng.multinomial(
        SIZES_FOR_ESTIMATES, [v.number_fraction for v in views])
    r_eq, r_b = [], []
    for v, k in zip(views, counts):
        scale = size_distribution_of(v).sample(int(k), rng) / (2.0 * nominal_radii_of(v)[0])
        r_eq.append(nominal_radii_of(v)[0] * scale)
        r_b.append(nominal_radii_of(v)[1] * scale)
    r_eq, r_b = np.concatenate(r_eq), np.concatenate(r_b)
    c = case.resolved.list_reach - 2.0 * case.resolved.bounding_radius
    d = r_b[:, None] + r_b[None, :] + c
    return 0.5 * solid_fraction * float(np.mean(d**3) / np.mean(r_eq**3))


def candidate_capacity_of(case, engine):
    """The cell search's candidate slots for a bed of all ``count`` particles at the solid fraction the pair
    list is sized for (``BED_FRACTION_FOR_CAPACITY``): the particles of each particle's stencil cells
    (``NeighborFns.candidates_per_particle``). A denser bed overflows them as it does the list, and both grow."""
    per_particle = engine.neighbor_fns.candidates_per_particle(BED_FRACTION_FOR_CAPACITY / particle_volume_of(case))
    return capacity_bucket(int(math.ceil(case["particles"]["count"] * per_particle
                                         * case["neighbors"]["capacity_factor"])) + 64)


def initial_state_of(case, engine, params, forces=True, chunk_steps=None):
    """SimState at t = 0, its capacities allocated once for the bed of all ``count`` particles (or what
    the initial positions need, if more). Sized for the start alone, an at-once pour of sparse particles
    listed a few pairs and grew 1.5x at each overflow as its bed formed: 12-13 chunk recompiles
    (400-570 s of compiling) in each mini 4_1_2 run. forces, chunk_steps: as ``Engine.initial_state``'s."""
    particles = initial_particles(case)
    n = case["particles"]["count"]
    near = capacity_bucket(3 * n + 16) if case["particles"]["shape"] == "superquadric" else None
    return engine.initial_state(particles, params, pair_capacity=pair_capacity_of(case),
                                 candidate_capacity=candidate_capacity_of(case, engine), near_capacity=near, forces=forces,
                                 chunk_steps=chunk_steps)


def insert_batch(state, stream, t, case):
    """Activate the stream's particles due at time t [s] (deterministic per batch and seed)."""
    k = int(round(t / stream.interval))
    rng = np.random.default_rng([case["run"]["seed"], 1, k])
    particles, added = stream.insert(state.particles, t, rng, gravity=case["domain"]["gravity"])
    if not added:
        return state
    return replace(state, particles=particles)
