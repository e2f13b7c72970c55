"""A validated case's engine: its domain (box, floor and lid with their motions), its shape family's
pair geometry and the Engine of its settings. The device layer takes these as arguments and reads no
case; this is where a case's keys become them.
"""
from __future__ import annotations

from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.domain import Domain
from jaxdem.device.engine import Engine, even_exponent, make_engine
from jaxdem.device.shapes import pair_geometry
from jaxdem.device.walls import floor_and_lid
from jaxdem.host.config import clump_geometry_of, largest_d_max, species_views, sphere_species


def shape_exponent_of(spec):
    """n when every superquadric of the case (of every species) has n1 = n2 = n, an even integer (the fast
    path), else None (species of spheres left out: see ``spheres_among_of``)."""
    if spec["particles"]["shape"] != "superquadric":
        return None
    found = {even_exponent(v["particles"]["n1"], v["particles"]["n2"]) for v in species_views(spec)
             if not sphere_species(v)}  # made of spheres: not superquadrics
    return found.pop() if len(found) == 1 else None


def spheres_among_of(spec):
    """True when a superquadric case has species of spheres beside others: the integer-power path must then
    take each body's own n (a sphere solved with n = 8 would be a cube of its radius)."""
    views = species_views(spec)
    return (spec["particles"]["shape"] == "superquadric" and any(sphere_species(v) for v in views)
            and not all(sphere_species(v) for v in views))


def isotropic_of(spec):
    """True when every superquadric of the case (of every species) has a = b = c and n1 = n2: an isotropic
    inertia tensor (the paper's cubes)."""
    return all(v["particles"]["a"] == v["particles"]["b"] == v["particles"]["c"]
               and v["particles"]["n1"] == v["particles"]["n2"] for v in species_views(spec) if not sphere_species(v))


def geometry_of(spec):
    """The pair geometry of the case's ``[particles] shape`` (the integer-power path and the isotropic
    rotation where they apply)."""
    shape = spec["particles"]["shape"]
    if shape == "clump":
        return clump_geometry_of(spec["particles"])
    if shape != "superquadric":
        return pair_geometry(shape)
    exponent = shape_exponent_of(spec)
    return pair_geometry(shape, shape_exponent=exponent, stragglers=spec["particles"]["stragglers"],
                         isotropic=isotropic_of(spec), spheres=exponent is not None and spheres_among_of(spec))


def domain_of(spec) -> Domain:
    """The case's Domain: its box and its floor and lid with their motions ([floor], [lid]; fixed: the
    paper's)."""
    d = spec["domain"]
    moving = {w: spec.resolved.wall_motions[w] for w in ("floor", "lid")}
    walls = None if not any(m.moves for m in moving.values()) else floor_and_lid(0.0, d["lz"], **moving)
    return Domain(lx=d["lx"], ly=d["ly"], z_bottom=0.0, z_top=d["lz"], walls=walls)


def build(spec, batch_size: int = 1, devices=None) -> Engine:
    """The Engine of a validated case (``config.load_case``) for ``batch_size`` members (spread over
    ``devices``, a list, when B > 1; see ``make_engine``)."""
    fm = spec["force_model"]
    model = ForceModel(fm["model"], fm["damping_stiffness"], fm["rolling"], precision=spec["run"]["precision"])
    return make_engine(domain_of(spec), model,
                       max_radius=spec.resolved.bounding_radius, d_max=largest_d_max(spec),
                       skin=spec["neighbors"]["skin"] * spec.resolved.radius,
                       max_overlap_fraction=spec["run"]["max_overlap_fraction"],
                       capacity_factor=spec["neighbors"]["capacity_factor"],
                       geometry=geometry_of(spec), batch_size=batch_size, devices=devices)
