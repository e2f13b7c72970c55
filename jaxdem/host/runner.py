"""From a validated case to a finished run: set-up, the host loop, outputs.

case -> materials, domain, force model, params -> initial state (insertion) ->
chunks of jitted lax.scan steps -> time series, snapshots, checkpoints ->
summary.json and figures.
"""
from __future__ import annotations

import math
import os

import numpy as np

import jaxdem
from jaxdem.host.config import (ConfigError, factory_of, insertion_top_of, particle_mass_of, particle_radii, particle_volume_of,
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
    """The case's Params; its run stops at its last step (``[run] duration`` / dt, rounded up to a step)."""
    return make_params(material_of(case), dt=time_step_of(case), gravity=case["domain"]["gravity"],
                       end_step=case.resolved.steps)


def steps_of(case):
    """(number of chunks, steps per chunk): the chunks covering the run's steps (the last one may stop
    before its end: ``case.resolved.steps``)."""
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


def memory_estimate(case) -> float:
    """Bytes one run of the case is estimated to need: its pair list for a bed at a packing of 0.6
    (half the neighbours within the list reach; 4 + 4 bytes of indices, 3 doubles of tangential
    history and the shape family's pair state per slot) and ~40 doubles per particle."""
    r = particle_radii(case)[0]
    slots = 0.5 * 0.6 * (case.resolved.list_reach / r) ** 3 * case["neighbors"]["capacity_factor"]
    return case["particles"]["count"] * (slots * (8 + (3 + geometry_of(case).pair_state) * 8) + 40 * 8)


RATE_ON_TWO_CORES = {"sphere": 2.0e5, "superquadric": 1.5e4}  # particle-steps/s measured on 2 CPU cores
# (benchmarks/RESULTS.md; the mini cube pours in docs/results.md)


def run_time_estimate(case) -> float:
    """Seconds one run of the case is estimated to take on 2 CPU cores."""
    return case["particles"]["count"] * case.resolved.steps / RATE_ON_TWO_CORES[case["particles"]["shape"]]


def machine_memory() -> float:
    """This machine's physical memory [bytes] (inf where it cannot be read)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def memory_limit(case) -> float:
    """``[run] max_memory_gb`` in bytes ("machine": ``machine_memory()``)."""
    limit = case["run"]["max_memory_gb"]
    return machine_memory() if limit == "machine" else float(limit) * 1e9


def check_resources(cases):
    """ConfigError, before anything is written, when the cases of one batch are estimated to need more
    memory together than ``[run] max_memory_gb`` allows (default: this machine's)."""
    need = sum(memory_estimate(c) for c in cases)
    limit = memory_limit(cases[0])
    if need > limit:
        what = f"{len(cases)} members of one batch need" if len(cases) > 1 else "the run needs"
        given = cases[0]["run"]["max_memory_gb"]
        raise ConfigError(f"[run] max_memory_gb = {_shown(given)} is not enough: {what} an estimated {need / 1e9:.3g} GB "
                          f"(particles.count = {cases[0]['particles']['count']}), more than "
                          + ("this machine's" if given == "machine" else "the") + f" {limit / 1e9:.3g} GB: fewer "
                          "particles (or members), or set [run] max_memory_gb higher to run it anyway")


def _shown(v):
    return f'"{v}"' if isinstance(v, str) else repr(v)


def derived_quantities(case) -> dict:
    """What `jaxdem info` prints: masses, reduced quantities, forces, time step, cost. Never raises on
    a validated case: a quantity that overflows a float is inf."""
    m, p = case["material"], case["particles"]
    r, r_bound, _ = particle_radii(case)
    with np.errstate(all="ignore"):
        return _derived_quantities(case, m, p, r, r_bound)


def _big(f, *args):
    try:
        return float(f(*args))
    except (OverflowError, ZeroDivisionError, FloatingPointError):
        return math.inf


def _derived_quantities(case, m, p, r, r_bound):
    mass = _big(sphere_mass, r, m["density"])  # the volume-equivalent sphere has the particle's volume
    E_eff = _big(effective_youngs_modulus, m["youngs_modulus"], m["poisson_ratio"], m["youngs_modulus"],
                 m["poisson_ratio"])
    r_eff = float(effective_radius(r, r))
    dt = time_step_of(case)
    n_chunks, chunk = steps_of(case)
    n = p["count"]
    f_c = _big(pull_off_force_jkr, m["surface_energy"], r_eff)
    return {
        "particle mass [kg]": mass,
        "volume-equivalent radius [m]": r,
        "bounding radius [m]": r_bound,
        "R* particle-particle [m]": r_eff,
        "E* particle-particle [Pa]": E_eff,
        "m* particle-particle [kg]": _big(effective_mass, mass, mass),
        "JKR pull-off force F_c = 3 pi gamma R* [N]": f_c,
        "largest JKR attraction (8/9) F_c [N]": 8 / 9 * f_c,
        "vdW force at contact A_H R*/(6 D_min^2) [N]": 4 * math.pi * m["surface_energy"] * r_eff,
        "weight m g [N]": mass * float(np.linalg.norm(case["domain"]["gravity"])),
        "Rayleigh time [s]": case.resolved.rayleigh_time,
        "Hertz contact time at 1 m/s [s]": _big(hertz_contact_time, mass / 2, r_eff, E_eff, 1.0),
        "time step [s]": dt,
        "steps": case.resolved.steps,
        "chunks x steps per chunk": f"{n_chunks} x {chunk}" + (
            f" (the last chunk stops after {case.resolved.steps - (n_chunks - 1) * chunk} steps)"
            if case.resolved.steps % chunk else ""),
        "simulated time [s]": case.resolved.steps * dt,
        "particles": n,
        "neighbour list reach [m]": case.resolved.list_reach,
        "estimated memory [MB]": memory_estimate(case) / 1e6,
        "estimated run time on 2 CPU cores [s]": run_time_estimate(case),
        **insertion_quantities(case),
    }


DAY = 86400.0


def info_warnings(case) -> list:
    """What `jaxdem info` warns of (a case that validates but may not be what was meant): an estimated
    memory above this machine's (or ``[run] max_memory_gb``; `jaxdem run` refuses it), a run time on
    2 CPU cores above a day."""
    out = []
    need, limit = memory_estimate(case), memory_limit(case)
    if need > limit:
        out.append(f"the run is estimated to need {need / 1e9:.3g} GB, more than "
                   + ("this machine's" if case["run"]["max_memory_gb"] == "machine" else "[run] max_memory_gb =")
                   + f" {limit / 1e9:.3g} GB: `jaxdem run` refuses it unless [run] max_memory_gb allows it")
    t = run_time_estimate(case)
    if t > DAY:
        out.append(f"the run is estimated to take {t / DAY:.3g} days on 2 CPU cores ({case.resolved.steps:.3g} steps "
                   f"of {case['particles']['count']} particles)")
    return out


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
    that many z-slabs, one per local device, ``device.decomposition``); then the figures. The
    directory is held (``run_dir.writing``) throughout: a second command writing there is refused.
    Resuming a run that has nothing left to run changes nothing and returns its summary.
    """
    from jaxdem.host.driver import finished_run, run_batch
    from jaxdem.host.run_dir import prepare_run_dir, writing
    check_resources([case])
    with writing(out_dir, must_exist=resume):
        prepare_run_dir(out_dir, resume=resume, force=force)
        if resume:
            done = finished_run(case, out_dir)
            if done is not None:  # nothing left to run: nothing is rewritten
                return done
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
