"""From a validated case to a finished run: set-up, the host loop, outputs.

case -> materials, domain, force model, params -> initial state (insertion) ->
chunks of jitted lax.scan steps -> time series, snapshots, checkpoints ->
summary.json and figures.
"""
from __future__ import annotations

import math

import numpy as np

import jaxdem
from jaxdem.host.config import (factory_of, insertion_top_of, particle_mass_of, particle_radii, particle_volume_of,
                           stream_interval_of, time_step_of)
from jaxdem.device.contact.normal.jkr import pull_off_force_jkr
from jaxdem.device.forces import make_params
from jaxdem.host.insertion import Body, StreamInsertion, initial_velocities, place_particles
from jaxdem.device.state import kinetic_energy
from jaxdem.host.io import write_summary
from jaxdem.device.materials import (Material, effective_mass, effective_radius, effective_youngs_modulus,
                              hertz_contact_time, rayleigh_time, sphere_mass)
from jaxdem.device.engine import domain_of, geometry_of
from jaxdem.device.neighbors import capacity_bucket
from jaxdem.device.state import make_spheres, make_superquadrics


def material_of(case) -> Material:
    return Material(**case["material"])


def params_of(case):
    return make_params(material_of(case), dt=time_step_of(case), gravity=case["domain"]["gravity"])


def steps_of(case):
    """(number of chunks, steps per chunk): whole chunks covering the duration."""
    return case.resolved.chunks, case["run"]["chunk_steps"]


def body_of(case) -> Body:
    """Placement geometry of the case's particle: bounding radius and, for superquadrics, the box."""
    p = case["particles"]
    r_bound = particle_radii(case)[1]
    return Body(r_bound) if p["shape"] == "sphere" else Body(r_bound, (p["a"], p["b"], p["c"]))


def _make_particles(case, pos, vel=None, orientation=None, active=None):
    p = case["particles"]
    rho = case["material"]["density"]
    if p["shape"] == "sphere":
        return make_spheres(pos, p["radius"], rho, velocity=vel, active=active)
    return make_superquadrics(pos, [p["a"], p["b"], p["c"], p["n1"], p["n2"]], rho, velocity=vel,
                              orientation=orientation, active=active)


def initial_particles(case):
    """The particle state at t = 0.

    at_once: random overlap-free positions (true shape) in [z_min, z_max], random
    orientations, Eq. 15 velocities. stream: all ``count`` slots allocated and
    inactive (parked in the factory); ``stream_of`` activates them batch by batch.
    """
    rng = np.random.default_rng(case["run"]["seed"])
    ins, n = case["insertion"], case["particles"]["count"]
    dom = domain_of(case)
    if ins["kind"] == "stream":
        lo, hi = factory_of(case)
        pos = np.column_stack([np.full(n, 0.5 * dom.lx), np.full(n, 0.5 * dom.ly), np.full(n, 0.5 * (lo + hi))])
        return _make_particles(case, pos, active=np.zeros(n, bool))
    pos, q = place_particles(dom, n, body_of(case), ins["z_min"], insertion_top_of(case), rng)
    vel = initial_velocities(n, ins["v_ad"], ins["v_vf"], rng)
    return _make_particles(case, pos, vel, q)


def stream_of(case) -> StreamInsertion | None:
    """The case's stream insertion (None for at-once insertion)."""
    ins = case["insertion"]
    if ins["kind"] != "stream":
        return None
    lo, hi = factory_of(case)
    return StreamInsertion(domain_of(case), body_of(case), 0.5 * (lo + hi), hi - lo, ins["mass_flow_rate"],
                           particle_mass_of(case), stream_interval_of(case)[0], case["particles"]["count"],
                           ins["v_ad"], ins["v_vf"])


BED_FRACTION_FOR_CAPACITY = 0.3  # solid fraction of the bed the first allocation is sized for


def pair_capacity_of(case):
    """Pair-list slots for a bed of all ``count`` particles at a solid fraction of 0.3 (a loose,
    cohesive bed): half the neighbours within the list reach. Denser beds overflow the list,
    which is then grown (and the step recompiled) a few times; every slot costs work each step,
    so sizing for the densest bed would slow loose beds down."""
    r = particle_radii(case)[0]
    per_particle = 0.5 * BED_FRACTION_FOR_CAPACITY * (case.resolved.list_reach / r) ** 3
    return capacity_bucket(int(math.ceil(case["particles"]["count"] * per_particle
                                         * case["neighbors"]["capacity_factor"])) + 64)


def cell_capacity_of(case):
    """Particles per neighbour cell (edge = list reach) in a bed at a solid fraction of 0.8
    (cells are few and cheap, so they are sized for the densest bed)."""
    return capacity_bucket(int(math.ceil(0.8 * case.resolved.list_reach ** 3 / particle_volume_of(case)
                                         * case["neighbors"]["capacity_factor"])) + 2)


def initial_state_of(case, engine, params):
    """SimState at t = 0, its capacities allocated once for the bed of all ``count`` particles (or what
    the initial positions need, if more). Sized for the start alone, an at-once pour of sparse particles
    listed a few pairs and grew 1.5x at each overflow as its bed formed: 12-13 chunk recompiles
    (400-570 s of compiling) in each mini 4_1_2 run."""
    particles = initial_particles(case)
    n = case["particles"]["count"]
    near = None if case["particles"]["shape"] == "sphere" else capacity_bucket(3 * n + 16)
    return engine.initial_state(particles, params, pair_capacity=pair_capacity_of(case),
                                 cell_capacity=cell_capacity_of(case), near_capacity=near)


def insert_batch(state, stream, t, case):
    """Activate the stream's particles due at time t [s] (deterministic per batch and seed)."""
    k = int(round(t / stream.interval))
    rng = np.random.default_rng([case["run"]["seed"], 1, k])
    particles, added = stream.insert(state.particles, t, rng, gravity=case["domain"]["gravity"])
    if not added:
        return state
    from jaxdem.device._pytree import replace
    return replace(state, particles=particles)


def derived_quantities(case) -> dict:
    """What `jaxdem info` prints: masses, reduced quantities, forces, time step, cost."""
    m, p = case["material"], case["particles"]
    r, r_bound, _ = particle_radii(case)
    mass = float(sphere_mass(r, m["density"]))  # the volume-equivalent sphere has the particle's volume
    E_eff = float(effective_youngs_modulus(m["youngs_modulus"], m["poisson_ratio"], m["youngs_modulus"],
                                           m["poisson_ratio"]))
    r_eff = float(effective_radius(r, r))
    dt = time_step_of(case)
    n_chunks, chunk = steps_of(case)
    n = p["count"]
    # pair list: half the neighbours within the list reach at a packing of 0.6 (4 + 4 bytes of indices,
    # 3 doubles of tangential history and the shape family's pair state per slot) + ~40 doubles per particle
    slots = 0.5 * 0.6 * (case.resolved.list_reach / r) ** 3 * case["neighbors"]["capacity_factor"]
    mem = n * (slots * (8 + (3 + geometry_of(case).pair_state) * 8) + 40 * 8)
    # particle-steps/s measured on 2 CPU cores (benchmarks/RESULTS.md; mini cube pours in docs/results.md)
    rate = 2.0e5 if p["shape"] == "sphere" else 1.5e4
    return {
        "particle mass [kg]": mass,
        "volume-equivalent radius [m]": r,
        "bounding radius [m]": r_bound,
        "R* particle-particle [m]": r_eff,
        "E* particle-particle [Pa]": E_eff,
        "m* particle-particle [kg]": float(effective_mass(mass, mass)),
        "JKR pull-off force F_c = 3 pi gamma R* [N]": float(pull_off_force_jkr(m["surface_energy"], r_eff)),
        "largest JKR attraction (8/9) F_c [N]": 8 / 9 * float(pull_off_force_jkr(m["surface_energy"], r_eff)),
        "vdW force at contact A_H R*/(6 D_min^2) [N]": 4 * math.pi * m["surface_energy"] * r_eff,
        "weight m g [N]": mass * float(np.linalg.norm(case["domain"]["gravity"])),
        "Rayleigh time [s]": rayleigh_time(r, m["density"], m["youngs_modulus"], m["poisson_ratio"]),
        "Hertz contact time at 1 m/s [s]": float(hertz_contact_time(mass / 2, r_eff, E_eff, 1.0)),
        "time step [s]": dt,
        "steps": n_chunks * chunk,
        "chunks x steps per chunk": f"{n_chunks} x {chunk}",
        "simulated time [s]": n_chunks * chunk * dt,
        "particles": n,
        "neighbour list reach [m]": case.resolved.list_reach,
        "estimated memory [MB]": mem / 1e6,
        "estimated run time on 2 CPU cores [s]": n * n_chunks * chunk / rate,
        **insertion_quantities(case),
    }


def insertion_quantities(case) -> dict:
    """At-once: the initial packing fraction; stream: factory, batches and feed time."""
    ins, d, n = case["insertion"], case["domain"], case["particles"]["count"]
    v = particle_volume_of(case)
    if ins["kind"] == "at_once":
        top = insertion_top_of(case)
        return {"initial packing fraction (insertion region)": n * v / (d["lx"] * d["ly"] * (top - ins["z_min"]))}
    lo, hi = factory_of(case)
    interval, k = stream_interval_of(case)
    per_batch = ins["mass_flow_rate"] * interval / particle_mass_of(case)
    return {"factory z range [m]": f"{lo:.6g} .. {hi:.6g}",
            "batch interval [s] (chunks)": f"{interval:.6g} ({k})",
            "particles per batch": per_batch,
            "factory packing fraction of a batch": per_batch * v / (d["lx"] * d["ly"] * (hi - lo)),
            "feed time for all particles [s]": n * particle_mass_of(case) / ins["mass_flow_rate"]}


def run_case(case, out_dir, resume=False, progress=None, make_figures=True, force=False, devices=None):
    """Run a validated case into ``out_dir``; return the summary dict.

    A directory that holds another run is refused (``run_dir.RunDirectoryError``)
    unless ``force`` (its run files are removed first). resume=True continues from
    ``out_dir/checkpoint.h5`` bit for bit; the case must be the stored one, except
    for a longer ``[run] duration`` (``config.check_resume``). Ctrl-C writes a
    checkpoint after the last completed chunk and raises ``driver.RunInterrupted``.
    The run itself is ``driver.run_batch`` with one member (``devices`` > 1: the column cut into
    that many z-slabs, one per local device, ``device.decomposition``); then the figures.
    """
    from jaxdem.host.driver import run_batch
    from jaxdem.host.run_dir import prepare_run_dir
    prepare_run_dir(out_dir, resume=resume, force=force)
    summary = run_batch([case], [out_dir], resume=resume, progress=progress, devices=devices)[0]
    from jaxdem.analysis.run_report import add_bed_summary
    summary = add_bed_summary(out_dir, case, summary)
    if make_figures and case["run"]["snapshots"]:  # figures and run.xdmf are drawn from the snapshots
        from jaxdem.analysis.plots import run_figures
        summary["figures"] = run_figures(out_dir)
        write_summary(out_dir, summary)
    return summary


def summarize(case, state, dt, wall, steps_run, regrowths=0) -> dict:
    """Summary of a finished run: counts, energies, neighbour work and speed (the bed is the
    analysis's: ``analysis.run_report.add_bed_summary``, called by ``run_case`` and the sweep)."""
    p = state.particles
    n = int(np.sum(np.asarray(p.active)))
    return {
        "name": case["run"]["name"], "jaxdem_version": jaxdem.__version__,
        "steps": int(state.step), "time_s": int(state.step) * dt, "dt_s": dt, "particles": n,
        "kinetic_energy_J": kinetic_energy(p), "contacts": int(state.contacts),
        "contacts_per_particle": 2 * int(state.contacts) / max(n, 1),
        "max_overlap_ratio": float(state.max_overlap_ratio),
        "neighbour_builds": int(state.neighbors.n_builds),
        "neighbour_reallocations": regrowths, "wall_time_s": wall,
        "shape": case["particles"]["shape"], "insertion": case["insertion"]["kind"],
        "particle_steps_per_s": n * steps_run / max(wall, 1e-9),
    }
