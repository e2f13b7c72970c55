"""What a case will cost and what it means, before it runs: `jaxdem info`'s derived quantities, the memory
and run-time estimates, and the check that refuses a run needing more memory than allowed.
"""
from __future__ import annotations

import math
import os

import numpy as np

from jaxdem.device.contact.normal.jkr import pull_off_force_jkr
from jaxdem.device.materials import (
    effective_mass,
    effective_radius,
    effective_youngs_modulus,
    hertz_contact_time,
    sphere_mass,
)
from jaxdem.host.case_engine import geometry_of
from jaxdem.host.config import (
    ConfigError,
    factory_of,
    insertion_top_of,
    particle_mass_of,
    particle_radii,
    particle_volume_of,
    species_views,
    stream_interval_of,
    time_step_of,
)
from jaxdem.host.initial_state import listed_pairs_per_particle, particle_sizes_of, particle_species_of, steps_of
from jaxdem.host.size_distribution import volume_quantiles


def memory_estimate(case) -> float:
    """Bytes one run of the case is estimated to need: its pair list for a bed at a packing of 0.6
    (half the neighbours within the list reach; 4 + 4 bytes of indices, 3 doubles of tangential
    history and the shape family's pair state per slot) and ~40 doubles per particle."""
    slots = listed_pairs_per_particle(case, 0.6) * case["neighbors"]["capacity_factor"]
    return case["particles"]["count"] * (slots * (8 + (3 + geometry_of(case).pair_state) * 8) + 40 * 8)


RATE_ON_TWO_CORES = {"sphere": 2.0e5, "superquadric": 1.5e4, "clump": 2.7e3}  # particle-steps/s measured on 2 CPU cores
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
        **size_quantities(case),
        **insertion_quantities(case),
    }


def size_quantities(case) -> dict:
    """With a size distribution: d10/d50/d90 by volume of the particles the run will insert (drawn with its
    seed), their size ratio, the sizes that can be drawn, and what the time step is set by."""
    if case.get("species"):
        return species_quantities(case)
    if case["particles"]["size_distribution"] == "mono":
        return {}
    d = particle_sizes_of(case)
    d10, d50, d90 = volume_quantiles(d)
    lo, hi = case.resolved.size_range
    return {"size distribution": case["particles"]["size_distribution"],
            "d10 / d50 / d90 by volume of the particles [m]": f"{d10:.4g} / {d50:.4g} / {d90:.4g}",
            "size ratio d_max / d_min of the particles": float(d.max() / d.min()),
            "d90 / d10": d90 / d10,
            "sizes that can be drawn [m]": f"{lo:.4g} .. {hi:.4g}",
            "time step set by the smallest size [m]": lo}


def species_quantities(case) -> dict:
    """With [[species]]: each species' particles (count and share of number and of mass), its d10/d50/d90 by
    volume and its material where it differs from [material]; the sizes of all."""
    sid, d = particle_species_of(case), particle_sizes_of(case)
    views = species_views(case)
    mass = np.array([v["material"]["density"] for v in views])[sid] * np.pi / 6.0 * d**3
    out = {}
    for s, (v, t) in enumerate(zip(views, case["species"])):
        mine = sid == s
        line = f"{int(mine.sum())} particles ({mine.mean():.3g} by number, {mass[mine].sum() / mass.sum():.3g} by mass)"
        if mine.any():
            d10, d50, d90 = volume_quantiles(d[mine])
            line += f"; d10 / d50 / d90 by volume {d10:.4g} / {d50:.4g} / {d90:.4g} m"
        if t["material"]:
            line += "; material " + ", ".join(f"{k} = {x:g}" for k, x in t["material"].items())
        out[f"species {v.name}"] = line
    lo, hi = case.resolved.size_range
    out.update({"size ratio d_max / d_min of the particles": float(d.max() / d.min()),
                "sizes that can be drawn [m]": f"{lo:.4g} .. {hi:.4g}"})
    return out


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
