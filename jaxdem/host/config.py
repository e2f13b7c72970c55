"""Case files (TOML) and their validation.

A case is a TOML file with the sections below. Every key is checked: unknown
keys, missing required keys, wrong types and out-of-range values raise
``ConfigError`` naming the key, the value and what is allowed. ``SCHEMA`` is
the single source of the case-file reference (``jaxdem keys`` prints it).
"""
from __future__ import annotations

import copy
import math
import os
import tomllib
from dataclasses import dataclass

from jaxdem.device.contact.force_model import DAMPING_STIFFNESS, PRECISIONS, ForceModel, interaction_range
from jaxdem.device.contact.registry import model_names, rolling_names, split_model
from jaxdem.device.materials import Material, rayleigh_time
from jaxdem.device.shapes import geometry_names, pair_geometry
from jaxdem.device.shapes.registry import ShapeKey, case_keys
from jaxdem.device.shapes.clump import cube_template
from jaxdem.device.shapes.superquadric import bounding_radius, volume_equivalent_radius
from jaxdem.device.walls import MOTIONS, Motion
from jaxdem.host.insertion import default_interval
from jaxdem.host.size_distribution import (
    SIGMA_BOUND,
    Lognormal,
    Monodisperse,
    SizeClasses,
    check_size_classes,
    read_size_table,
)
from jaxdem.host.spec import CaseSpec, Resolved, thawed, freeze


class ConfigError(ValueError):
    """A case file (or --set override) that cannot be run, with the key, value and what is allowed."""


REQUIRED = object()
MAX_CHUNK_STEPS = 1_000_000  # steps of one compiled chunk: the host sees the run (progress, Ctrl-C) between chunks
DEFAULT_MAX_STEPS = 1_000_000_000  # [run] max_steps: the paper's longest runs take ~1e7 steps
RANDOM_PLACEMENT_LIMIT = 0.3841  # random sequential addition of spheres jams at this solid fraction (3D)
DENSEST_PACKING = {"sphere": math.pi / math.sqrt(18.0), "superquadric": 1.0,  # a shape's densest packing (cubes tile)
                   "clump": math.pi / 6.0}  # tiled cubes of n^3 touching spheres: the spheres fill pi/6 of space


@dataclass(frozen=True)
class Key:
    """One case-file key of the SCHEMA: its type, default, description, check (value -> error text or None),
    unit and whether +-inf is allowed."""
    kind: type | tuple
    default: object
    doc: str
    check: object = None  # callable(value) -> error text or None
    unit: str = ""
    allow_inf: bool = False  # a float key may be +-inf only where this says so (none does today)


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _in(lo, hi, lo_open=True, hi_open=False):
    def f(v):
        ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        return None if ok else f"must be in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    return f


def _int_in(lo, hi):
    return lambda v: None if lo <= v <= hi else f"must be an integer in [{lo}, {hi}]"


def _one_of(options):
    return lambda v: None if v in options else f"must be one of {list(options)}"


def _vec3(v):
    ok = isinstance(v, list) and len(v) == 3 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
    return None if ok else "must be a list of 3 finite numbers"


def _strings(v):
    return None if all(isinstance(x, str) for x in v) else "must be a list of strings"


def _word_or_number(word, positive=True):
    """A check for keys whose default is a word (\"auto\", \"top\") and otherwise a number > 0 (or >= 0)."""
    bound = "> 0" if positive else ">= 0"

    def check(v):
        if isinstance(v, str):
            return None if v == word else f'must be "{word}" or a number {bound}'
        ok = v > 0 if positive else v >= 0
        return None if ok else f'must be "{word}" or a number {bound} (negative numbers are not a default marker)'
    return check


_dt = _word_or_number("auto")


_CHECKS = {"positive": lambda: _positive, "in": lambda lo, hi: _in(lo, hi, lo_open=False), "int_in": _int_in,
           "one_of": _one_of}


def _family_key(key: ShapeKey) -> Key:
    """A shape family's declared case key (``shapes.registry.ShapeKey``) as a schema Key."""
    return Key(key.kind, key.default, key.doc, _CHECKS[key.check[0]](*key.check[1:]), key.unit)


FAMILY_KEYS = {family: {k: _family_key(v) for k, v in keys.items()} for family, keys in case_keys().items()}


def _finite(v):
    return None


def _wall_keys(which):
    """The keys of the [floor] or [lid] section: the wall's prescribed motion (``walls.Motion``)."""
    return {
        "motion": Key(str, "fixed", f"how the {which} moves along its normal (+ into the domain; the floor may "
                      'not go below z = 0): "fixed", "velocity" (at `speed`), "sinusoid" (from rest up to '
                      "`amplitude` and back, `frequency` times a second) or \"taps\" (`taps` lifts by `amplitude` "
                      "over `lift_time`, each dropped in free fall under gravity, `frequency` taps a second)",
                      _one_of(MOTIONS)),
        "speed": Key(float, 0.0, f"velocity: the {which}'s speed along its normal (+ into the domain)", _finite, "m/s"),
        "amplitude": Key(float, 0.0, "sinusoid: peak displacement; taps: lift height", _non_negative, "m"),
        "frequency": Key(float, 0.0, "sinusoid: oscillations per second; taps: taps per second", _non_negative,
                         "1/s"),
        "start": Key(float, 0.0, "when the motion starts", _non_negative, "s"),
        "stop": Key((str, float), "never", 'velocity, sinusoid: when the motion ends ("never"); the wall stays '
                    "where it got to", _word_or_number("never"), "s"),
        "lift_time": Key(float, 0.0, "taps: duration of each lift (constant speed)", _non_negative, "s"),
        "taps": Key(int, 0, "taps: how many", _non_negative),
    }


SIZE_DISTRIBUTIONS = ("mono", "lognormal", "table")
SIZE_KEYS = {"mono": (), "lognormal": ("d50", "gsd", "size_basis", "size_min", "size_max"),
             "table": ("size_table", "size_classes")}  # the [particles] keys each size distribution reads
MOTION_KEYS = {"fixed": (), "velocity": ("speed", "start", "stop"),
               "sinusoid": ("amplitude", "frequency", "start", "stop"),
               "taps": ("amplitude", "frequency", "start", "lift_time", "taps")}  # the keys each motion reads
_MATERIAL = Material()  # the material defaults are the Material dataclass's (the paper's Table 1)


def _force_model_name(v):
    try:
        split_model(v)
    except ValueError as e:
        return str(e).split(": ", 1)[1]
    return None


SCHEMA = {
    "run": {
        "name": Key(str, "run", "label written to the outputs"),
        "duration": Key(float, REQUIRED, "simulated time", _positive, "s"),
        "dt": Key((str, float), "auto", 'time step; "auto" = dt_fraction x Rayleigh time', _dt, "s"),
        "dt_fraction": Key(float, 0.2, "fraction of the Rayleigh time used when dt = \"auto\"", _in(0, 0.5)),
        "chunk_steps": Key(int, 1000, "steps per jitted chunk (the last chunk of a run stops at its last "
                           "step: the duration is run to the step, not rounded up to whole chunks)",
                           _int_in(1, MAX_CHUNK_STEPS)),
        "snapshots": Key(int, 10, "number of state snapshots written over the run: evenly spaced chunk ends, the "
                         "last at the end of the run (at most the number of chunks); a tapped run adds one before "
                         "each tap", _non_negative),
        "checkpoint_every": Key(int, 20, "chunks between checkpoints", _positive),
        "seed": Key(int, 0, "random seed of the insertion", _non_negative),
        "max_overlap_fraction": Key(float, 0.5, "stop when an overlap exceeds this fraction of the radius",
                                    _in(0, 1)),
        "progress": Key(bool, True, "show a progress bar"),
        "max_steps": Key(int, DEFAULT_MAX_STEPS, "the most time steps (duration / dt) a run may take: a case that "
                         "needs more is refused before it starts (a run that cannot end); raise it knowingly",
                         _positive),
        "precision": Key(str, "double", 'arithmetic of the contact work: "double" (float64) or "mixed" (the contact '
                         "laws in float32, in each pair's own units, and the superquadric midway solve in float32; "
                         "positions, velocities, the tests before the solve, sums and the integrator in float64; "
                         "docs/physics.md)", _one_of(PRECISIONS)),
        "max_memory_gb": Key((str, float), "machine", 'the most memory a run may be estimated to need, checked '
                             'before it starts ("machine": the physical memory of the machine running it; a '
                             "number to allow more, knowingly)", _word_or_number("machine"), "GB"),
    },
    "material": {
        "density": Key(float, _MATERIAL.density, "particle density", _positive, "kg/m^3"),
        "youngs_modulus": Key(float, _MATERIAL.youngs_modulus, "Young's modulus E", _positive, "Pa"),
        "poisson_ratio": Key(float, _MATERIAL.poisson_ratio, "Poisson's ratio nu", _in(-1, 0.5, hi_open=True)),
        "friction": Key(float, _MATERIAL.friction, "coefficient of sliding friction mu_s", _non_negative),
        "restitution": Key(float, _MATERIAL.restitution, "coefficient of restitution e", _in(0, 1)),
        "surface_energy": Key(float, _MATERIAL.surface_energy, "surface energy density gamma of one surface", _non_negative, "J/m^2"),
        "d_min": Key(float, _MATERIAL.d_min, "van der Waals minimum distance D_min", _positive, "m"),
        "d_max": Key(float, _MATERIAL.d_max, "van der Waals cut-off distance D_max", _positive, "m"),
        "rolling_friction": Key(float, _MATERIAL.rolling_friction, "coefficient of rolling friction mu_r: the "
                                "rolling resistance's torque mu_r R* F_N (with [force_model] rolling)", _non_negative),
    },
    "particles": {
        "shape": Key(str, "sphere", "particle shape (a registered shape family, jaxdem/device/shapes/)",
                     _one_of(geometry_names())),
        **{k: key for keys in FAMILY_KEYS.values() for k, key in keys.items()},  # each family's own
        "count": Key(int, REQUIRED, "number of particles (capacity)", _positive),
        "size_distribution": Key(str, "mono", 'particle sizes: "mono" (every particle the shape as given), '
                                 '"lognormal" (d50, gsd, size_basis, size_min, size_max) or "table" (size_table or '
                                 "size_classes); a size is the volume-equivalent diameter, and the shape is scaled "
                                 "to it at its aspect ratio and blockiness", _one_of(SIZE_DISTRIBUTIONS)),
        "d50": Key(float, 0.0, "lognormal: median volume-equivalent diameter on size_basis", _non_negative, "m"),
        "gsd": Key(float, 1.0, "lognormal: geometric standard deviation exp(sd of ln d), > 1", _non_negative),
        "size_basis": Key(str, "volume", 'lognormal: what d50 is the median of, "volume" (laser diffraction) or '
                          '"number"', _one_of(("volume", "number"))),
        "size_min": Key((str, float), "auto", f'lognormal: the smallest size drawn ("auto": d50 / gsd^{SIGMA_BOUND})',
                        _word_or_number("auto"), "m"),
        "size_max": Key((str, float), "auto", f'lognormal: the largest size drawn ("auto": d50 gsd^{SIGMA_BOUND})',
                        _word_or_number("auto"), "m"),
        "size_table": Key(str, "", "table: a CSV file of size classes, header d_low,d_high,volume_fraction (edges "
                          "in m; relative to the case file); read into size_classes when the case is loaded"),
        "size_classes": Key(list, [], "table: the size classes [[d_low, d_high, volume_fraction], ...] (edges in "
                            "m, fractions normalised; number uniform in ln d within a class)", check_size_classes),
    },
    "domain": {
        "lx": Key(float, REQUIRED, "periodic length in x", _positive, "m"),
        "ly": Key(float, REQUIRED, "periodic length in y", _positive, "m"),
        "lz": Key(float, REQUIRED, "height between the bottom and the top plate", _positive, "m"),
        "gravity": Key(list, [0.0, 0.0, -9.81], "gravitational acceleration", _vec3, "m/s^2"),
    },
    "force_model": {
        "model": Key(str, "jkr+vdw", 'force model "<normal>[+<non-bonded>...]" of registered contact laws, '
                     f"one of {model_names()}", _force_model_name),
        "damping_stiffness": Key(str, "overlap", "stiffness in the damping: sqrt(R* delta) or the JKR a",
                                 _one_of(DAMPING_STIFFNESS)),
        "rolling": Key(str, "none", 'rolling resistance: "none", or a registered law ("constant_torque": mu_r R* F_N '
                       "against the relative rolling, docs/physics.md)", _one_of(rolling_names())),
    },
    "insertion": {
        "kind": Key(str, "at_once", "insertion method: all particles at t = 0 in [z_min, z_max], or a stream "
                    "from a factory region", _one_of(("at_once", "stream"))),
        "z_min": Key(float, 0.0, "bottom of the at-once insertion region", _non_negative, "m"),
        "z_max": Key((str, float), "top", 'top of the at-once insertion region ("top": the top plate)',
                     _word_or_number("top"), "m"),
        "v_ad": Key(float, 0.0, "average downward velocity (paper Eq. 15)", _non_negative, "m/s"),
        "v_vf": Key(float, 0.0, "vertical velocity fluctuation (paper Eq. 15)", _non_negative, "m/s"),
        "factory_center": Key((str, float), "top", 'stream: centre height of the factory region ("top": its top '
                              "touches the top plate)", _word_or_number("top"), "m"),
        "factory_height": Key((str, float), "auto", "stream: height of the factory region (full cross-section; "
                              '"auto": 267 x 2a as in the paper, capped at lz)', _word_or_number("auto"), "m"),
        "mass_flow_rate": Key(float, 0.0, "stream: mass inserted per second", _non_negative, "kg/s"),
        "interval": Key((str, float), "auto", 'stream: time between batches, rounded to whole chunks; "auto" = '
                        "time to fall the factory height from v_ad", _dt, "s"),
    },
    "analysis": {
        "bed_contact_tolerance": Key(float, 0.05, "bounding spheres closer than (1 + tol) x (r_i + r_j) are in "
                                     "touch (bed = particles linked to the bottom plate through touches)",
                                     _in(0, 1, lo_open=False)),
        "falling_z_min": Key((str, float), "auto", 'bottom of the falling-particle window ("auto": 1/3 of the way '
                             "from the bed top to the factory; paper: 1 mm)", _word_or_number("auto", False), "m"),
        "falling_z_max": Key((str, float), "auto", 'top of the falling-particle window ("auto": 2/3 of the way; '
                             "paper: 2 mm)", _word_or_number("auto", False), "m"),
    },
    "sweep": {
        "vary": Key(list, [], 'what `jaxdem sweep CASE` varies when no --vary is given: "section.key=v1,v2,..." '
                    "strings", _strings),
        "zip": Key(bool, False, "pair the varied lists element by element instead of taking their product"),
        "seeds": Key(int, 1, "run every member with this many insertion seeds (run.seed, run.seed + 1, ...; "
                     "one vmapped batch where shapes agree); sweep_stats.json: mean, std, standard error",
                     _positive),
    },
    "floor": _wall_keys("floor"),
    "lid": _wall_keys("lid"),
    "tapping": {
        "taps": Key(int, 0, "taps of the column after the pour (0: none): at each, the container's drop from "
                    "`height` stops on its base, every particle then moving down at sqrt(2 g height) relative to "
                    "it; the bed is measured before each tap and at the end (analysis.json: packing against tap "
                    "count, the Hausner ratio)", _non_negative),
        "height": Key(float, 3e-3, "drop height of a tap (USP <616>, ISO 787-11: 3 mm)", _positive, "m"),
        "start": Key(float, 0.0, "time of the first tap (rounded to a chunk; the pour has settled by then)",
                     _non_negative, "s"),
        "interval": Key(float, 0.0, "time between taps: the bed's rest after each (whole chunks, at least one)",
                        _non_negative, "s"),
    },
    "neighbors": {
        "skin": Key(float, 0.4, "Verlet skin as a fraction of the radius", _positive),
        "capacity_factor": Key(float, 1.25, "margin on measured neighbour capacities", _in(1, 10, lo_open=False)),
    },
}


def _type_ok(kind, v):
    kinds = kind if isinstance(kind, tuple) else (kind,)
    for k in kinds:
        if k is float and isinstance(v, (int, float)) and not isinstance(v, bool):
            return True
        if k is int and isinstance(v, int) and not isinstance(v, bool):
            return True
        if k is not float and k is not int and isinstance(v, k):
            return True
    return False


def _type_name(kind):
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join({float: "a number", int: "an integer", str: "a string", bool: "true/false",
                        list: "a list"}[k] for k in kinds)


def validate(raw: dict, stored: bool = False, base_dir: str = ".") -> CaseSpec:
    """Check a parsed case against SCHEMA; return it with defaults filled in, frozen, placeholders resolved.

    stored: the case of a run already made (``stored_case``): the checks added after runs were stored
    that only concern starting a run (snapshots against chunks) are not made again. base_dir: where a
    relative ``[particles] size_table`` is read from (``load_case``: the case file's folder)."""
    if not isinstance(raw, dict):
        raise ConfigError("a case must be a TOML table")
    for section in raw:
        if section not in SCHEMA and section != "species":
            raise ConfigError(f"unknown section [{section}]; allowed sections: {sorted(SCHEMA)} and [[species]]")
    case = {}
    for section, keys in SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise ConfigError(f"[{section}] must be a table, got {given!r}")
        case[section] = _checked_keys(f"[{section}]", keys, given)
    if "species" in raw:
        _check_species(case, raw, base_dir)
    else:
        _check_shape_keys(case["particles"], raw.get("particles", {}))
        _check_size_keys(case["particles"], raw.get("particles", {}), base_dir)
    for wall in ("floor", "lid"):
        _check_motion_keys(case, wall, raw.get(wall, {}))
    _cross_checks(case)
    _check_walls(case)
    _check_tapping(case)
    _check_run_length(case, stored)
    _check_placement(case)
    return freeze(case, _resolve(case))


def _checked_keys(where, keys, given) -> dict:
    """The keys of one table (``where``: how errors name it, e.g. "[run]") checked against their ``Key``s:
    unknown, missing, mistyped and out-of-range values refused; defaults filled in."""
    for k in given:
        if k not in keys:
            raise ConfigError(f"unknown key {where} {k} = {given[k]!r}; allowed keys: {sorted(keys)}")
    out = {}
    for k, spec in keys.items():
        if k not in given:
            if spec.default is REQUIRED:
                raise ConfigError(f"missing key {where} {k}: {spec.doc}" + (f" [{spec.unit}]" if spec.unit else ""))
            out[k] = copy.deepcopy(spec.default)
            continue
        v = given[k]
        if not _type_ok(spec.kind, v):
            raise ConfigError(f"{where} {k} = {v!r} has the wrong type: must be {_type_name(spec.kind)}")
        if isinstance(v, int) and not isinstance(v, bool) and spec.kind is float:
            v = float(v)
        if isinstance(v, float) and not math.isfinite(v) and not (spec.allow_inf and not math.isnan(v)):
            raise ConfigError(f"{where} {k} = {v!r} is not allowed: must be a finite number"
                              + (f" [{spec.unit}]" if spec.unit else ""))
        if spec.check is not None:
            msg = spec.check(v)
            if msg:
                raise ConfigError(f"{where} {k} = {v!r} is not allowed: {msg}"
                                  + (f" [{spec.unit}]" if spec.unit else ""))
        out[k] = v
    return out


SPECIES_KEYS = {  # a [[species]] table's own keys; the rest: [particles] keys (species_particle_keys) and `material`
    "name": Key(str, "", "the species' name in the outputs (default species1, species2, ...)"),
    "mass_fraction": Key(float, 0.0, "its share of the particles' mass (every species gives "
                         "mass_fraction, or every one number_fraction; they sum to 1)", _in(0, 1)),
    "number_fraction": Key(float, 0.0, "its share of the particles' number", _in(0, 1)),
}
FAMILY_SETTINGS = {k for keys in case_keys().values() for k, key in keys.items() if not key.of_particle}


def species_particle_keys():
    """The [particles] keys a [[species]] table gives for its own particles: the families' particle keys and
    the size distribution's (not the family, the count or a family's run settings)."""
    return {k: key for k, key in SCHEMA["particles"].items()
            if k not in ("shape", "count") and k not in FAMILY_SETTINGS}


@dataclass(frozen=True)
class Species:
    """One species of a case as the functions of one kind of particle read it: ``view["particles"]`` (the
    run's family and the species' shape and size keys) and ``view["material"]`` ([material] with the
    species' own values over it). name: None for a case without [[species]] (one view of its sections)."""

    name: str | None
    number_fraction: float  # its share of the particles' number
    particles: dict
    material: dict

    def __getitem__(self, section):
        return {"particles": self.particles, "material": self.material}[section]

    def get(self, key, default=None):
        """A view's table-like ``get``: a species has no species of its own (always ``default``)."""
        return default  # a view has no species of its own


def sphere_species(view) -> bool:
    """True for a species of superquadric spheres (a = b = c, n1 = n2 = 2) in a case with [[species]]: its
    particles are made as spheres (the superquadric family takes them; sphere pairs use the sphere geometry)."""
    p = view["particles"]
    return (view.name is not None and p["shape"] == "superquadric" and p["a"] == p["b"] == p["c"]
            and p["n1"] == p["n2"] == 2.0)


def species_views(case) -> tuple:
    """The case's species (``Species``), in the order of its [[species]] tables (a particle's species id is
    its index; the materials' ids too); a case without them: one view of [particles] and [material].
    Mass fractions become number fractions x_s = (w_s / m_s) / sum_t (w_t / m_t), m_s the species'
    mean particle mass."""
    tables = case.get("species")
    if not tables:
        return (Species(None, 1.0, case["particles"], case.get("material")),)
    shape = case["particles"]["shape"]
    views = [Species(t["name"], 0.0, {"shape": shape, **{k: v for k, v in t.items() if k in species_particle_keys()}},
                     {**case["material"], **t["material"]}) for t in tables]
    if "number_fraction" in tables[0]:
        weights = [t["number_fraction"] for t in tables]
    else:
        weights = [t["mass_fraction"] / _particle_mass(v) for t, v in zip(tables, views)]
    total = sum(weights)
    return tuple(Species(v.name, w / total, v.particles, v.material) for v, w in zip(views, weights))


def _check_species(case, raw, base_dir):
    """The [[species]] tables: each its fraction, its particles' shape keys (the [particles] family's) and size
    keys, its material's own values; [particles] then gives the family and the count only. The validated case
    holds them as a list, every particle key filled in, each ``material`` with the values it gives."""
    tables = raw["species"]
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"species = {tables!r} is not allowed: give one [[species]] table per species")
    p, given_p = case["particles"], raw.get("particles", {})
    if p["shape"] == "clump":
        raise ConfigError('[[species]] is not allowed with [particles] shape = "clump": a run\'s clumps share one '
                          "template (use superquadrics or spheres for species)")
    own = species_particle_keys()
    for k in own:
        if k in given_p:
            raise ConfigError(f"[particles] {k} = {given_p[k]!r} does not apply with [[species]]: each species gives "
                              "its own shape and size keys; move it into the [[species]] tables")
        p.pop(k, None)
    out, basis = [], None
    for n, t in enumerate(tables, 1):
        where = f"[[species]] #{n}" + (f" ({t['name']!r})" if isinstance(t.get("name"), str) else "")
        for k in t:
            if k not in SPECIES_KEYS and k not in own and k != "material":
                raise ConfigError(f"unknown key {where} {k} = {t[k]!r}; allowed keys: "
                                  f"{sorted(SPECIES_KEYS) + ['material'] + sorted(SHAPE_KEYS[p['shape']])} and "
                                  "the size keys of [particles]")
        mine = _checked_keys(where, SPECIES_KEYS, {k: v for k, v in t.items() if k in SPECIES_KEYS})
        fractions = [k for k in ("mass_fraction", "number_fraction") if k in t]
        if len(fractions) != 1:
            raise ConfigError(f"{where}: give one of mass_fraction or number_fraction (given: "
                              f"{', '.join(fractions) or 'neither'})")
        if basis is not None and fractions[0] != basis:
            raise ConfigError(f"{where} {fractions[0]} = {t[fractions[0]]!r} is not allowed: the species before it "
                              f"give {basis}; give the same fraction in every [[species]]")
        basis = fractions[0]
        name = mine["name"] or f"species{n}"
        if any(e["name"] == name for e in out):
            raise ConfigError(f"{where} name = {name!r} is not allowed: another species has it")
        given = {k: v for k, v in t.items() if k in own}
        sp = {"shape": p["shape"], **_checked_keys(where, own, given)}
        _check_shape_keys(sp, given, where)
        _check_size_keys(sp, given, base_dir, where)
        del sp["shape"]
        material = t.get("material", {})
        if not isinstance(material, dict):
            raise ConfigError(f"{where} material = {material!r} must be a table: [species.material] after its "
                              "[[species]]")
        checked = _checked_keys(f"{where} material", SCHEMA["material"], material)
        out.append({"name": name, basis: mine[basis], **sp, "material": {k: checked[k] for k in material}})
    total = sum(e[basis] for e in out)
    if abs(total - 1.0) > 1e-6:
        raise ConfigError(f"[[species]] {basis} = {[e[basis] for e in out]} is not allowed: the fractions sum to "
                          f"{total:.6g}, they must sum to 1")
    case["species"] = out


def _resolve(case) -> Resolved:
    """Every placeholder of a checked case, resolved: the one place where the words and defaults
    ("auto", "top", the factory, the interval) become numbers."""
    r_eq, r_b, half = _radii(case)
    stream = case["insertion"]["kind"] == "stream"
    interval = _stream_interval(case) if stream else (None, None)
    volume = _particle_volume(case)
    reach = interaction_range(ForceModel(case["force_model"]["model"]), largest_d_max(case))
    dt = _time_step(case)
    return Resolved(dt=dt, rayleigh_time=_rayleigh_time(case), radius=r_eq, bounding_radius=r_b,
                    half_size=half, particle_volume=volume, particle_mass=_particle_mass(case),
                    insertion_top=_insertion_top(case), factory=_factory(case) if stream else None,
                    stream_interval=interval[0], stream_interval_chunks=interval[1],
                    interaction_range=reach, list_reach=2 * r_b + reach + case["neighbors"]["skin"] * r_eq,
                    steps=_total_steps(case), chunks=-(-_total_steps(case) // case["run"]["chunk_steps"]),
                    wall_motions={w: motion_of(case, w) for w in ("floor", "lid")},
                    size_range=_size_range(case), tap_times=_tap_times(case))


def _size_range(case):
    """(smallest, largest) volume-equivalent diameter [m] any particle of the case can be drawn with."""
    ranges = [size_distribution_of(v).support for v in species_views(case)]
    return min(lo for lo, _ in ranges), max(hi for _, hi in ranges)


SHAPE_KEYS = {family: tuple(keys) for family, keys in FAMILY_KEYS.items()}  # keys only one shape reads


def _check_shape_keys(p, given, where="[particles]"):
    """A particle key of another shape is an error, not silently ignored; the validated case keeps
    only its own shape's keys."""
    shape = p["shape"]
    for other, keys in SHAPE_KEYS.items():
        if other == shape:
            continue
        for k in keys:
            if k in given:
                raise ConfigError(f"{where} {k} = {given[k]!r} does not apply to shape = {shape!r}: remove it "
                                  f"({shape} particles read {', '.join(SHAPE_KEYS[shape])}; {k} is a {other} key)")
            p.pop(k, None)


def _check_size_keys(p, given, base_dir, where="[particles]"):
    """The keys of the chosen size distribution only, and what they must be; a size table file is read
    into ``size_classes`` (the validated case holds the table, not the path)."""
    kind = p["size_distribution"]
    for k in [k for keys in SIZE_KEYS.values() for k in keys]:
        if k in SIZE_KEYS[kind]:
            continue
        if k in given:
            raise ConfigError(f"{where} {k} = {given[k]!r} does not apply to size_distribution = {kind!r}: remove "
                              f"it ({kind} reads {', '.join(SIZE_KEYS[kind]) or 'no size key'})")
        del p[k]
    if kind == "mono":
        return
    if p["shape"] == "clump":
        raise ConfigError(f"{where} size_distribution = {kind!r} is not allowed with shape = \"clump\": a clump "
                          "template has one size (use spheres or superquadrics for a size distribution)")
    if p["shape"] == "sphere":
        if "radius" in given:
            raise ConfigError(f"{where} radius = {given['radius']!r} does not apply with size_distribution = "
                              f"{kind!r}: the distribution gives every sphere its size; remove it")
        del p["radius"]
    if kind == "lognormal":
        if not p["d50"] > 0:
            raise ConfigError(f"{where} d50 = {p['d50']!r} is not allowed: size_distribution = \"lognormal\" needs "
                              "the median diameter d50 > 0 [m]")
        if not p["gsd"] > 1:
            raise ConfigError(f"{where} gsd = {p['gsd']!r} is not allowed: a lognormal's geometric standard "
                              "deviation must be > 1 (1 is one size: use size_distribution = \"mono\")")
        lo, hi = _lognormal_bounds(p)
        if not 0 < lo < p["d50"] < hi:
            raise ConfigError(f"{where} size_min = {p['size_min']!r}, size_max = {p['size_max']!r} is not allowed: "
                              f"need 0 < size_min < d50 = {p['d50']!r} < size_max [m]")
        return
    if p["size_table"]:
        path = os.path.join(base_dir, p["size_table"])
        if p["size_classes"]:
            raise ConfigError(f"{where} size_table = {p['size_table']!r} and size_classes are both given: give one")
        try:
            p["size_classes"] = read_size_table(path)
        except OSError as exc:
            raise ConfigError(f"{where} size_table = {p['size_table']!r}: cannot read {path!r}: "
                              f"{exc.strerror}") from None
        except ValueError as exc:
            raise ConfigError(f"{where} size_table = {p['size_table']!r}: {exc}") from None
        msg = check_size_classes(p["size_classes"])
        if msg:
            raise ConfigError(f"{where} size_table = {p['size_table']!r} is not allowed: its classes: {msg}")
    elif not p["size_classes"]:
        raise ConfigError(f"{where} size_distribution = \"table\" needs size_table (a CSV file) or size_classes")
    del p["size_table"]


def _lognormal_bounds(p):
    lo = p["d50"] / p["gsd"] ** SIGMA_BOUND if p["size_min"] == "auto" else p["size_min"]
    hi = p["d50"] * p["gsd"] ** SIGMA_BOUND if p["size_max"] == "auto" else p["size_max"]
    return lo, hi


SPHERE_SCALE_RADIUS = 1e-6  # [m] spheres of drawn sizes: the radius their per-particle scale factors multiply


def size_distribution_of(case):
    """The case's size distribution (``jaxdem.host.size_distribution``) of volume-equivalent diameters [m]
    (of one species: a case with species has one per species, ``species_views``)."""
    if case.get("species"):
        raise ValueError("a case with [[species]] has a size distribution per species: take each one's "
                         "(size_distribution_of(view) for view in species_views(case))")
    p = case["particles"]
    kind = p["size_distribution"]
    if kind == "mono":
        return Monodisperse(2.0 * nominal_radii_of(case)[0])
    if kind == "lognormal":
        return Lognormal(p["d50"], p["gsd"], p["size_basis"], *_lognormal_bounds(p))
    rows = p["size_classes"]
    return SizeClasses(tuple((float(r[0]), float(r[1])) for r in rows), tuple(float(r[2]) for r in rows))


def _check_motion_keys(case, wall, given):
    """A [floor] or [lid] key its motion does not read is an error; the validated case keeps its motion's keys."""
    motion = case[wall]["motion"]
    for k in list(case[wall]):
        if k == "motion" or k in MOTION_KEYS[motion]:
            continue
        if k in given:
            raise ConfigError(f"[{wall}] {k} = {given[k]!r} does not apply to motion = {motion!r}: remove it "
                              f"({motion} reads {', '.join(MOTION_KEYS[motion]) or 'no other key'})")
        del case[wall][k]


def motion_of(case, wall) -> Motion:
    """The ``walls.Motion`` of the case's [floor] or [lid] (a tap's drop falls under the case's gravity)."""
    w = case[wall]
    kw = {k: (math.inf if v == "never" else v) for k, v in w.items() if k != "motion"}
    return Motion(kind=w["motion"], drop_gravity=abs(case["domain"]["gravity"][2]), **kw)


def _reach_into(motion: Motion, duration):
    """The farthest a wall's motion takes it into the domain within the run [m] (velocity: either way)."""
    if motion.kind == "velocity":
        t = max(0.0, min(motion.stop, duration) - motion.start)
        return motion.speed * t
    return motion.amplitude if motion.moves else 0.0


def _tap_times(case):
    """The times [s] of the taps and, last, the end of the last tap's rest (chunk boundaries): start rounded
    to a chunk (at least the first), then every interval rounded to whole chunks (at least one); () without
    taps. The bed is measured at each."""
    t = case["tapping"]
    if not t["taps"]:
        return ()
    chunk = case["run"]["chunk_steps"] * _time_step(case)
    first = max(1, round(t["start"] / chunk))
    every = max(1, round(t["interval"] / chunk))
    return tuple((first + i * every) * chunk for i in range(t["taps"] + 1))


def _check_tapping(case):
    t = case["tapping"]
    if not t["taps"]:
        return
    if abs(case["domain"]["gravity"][2]) == 0:
        raise ConfigError(f"[tapping] taps = {t['taps']!r} is not allowed without gravity along z: a tap's speed is "
                          "sqrt(2 g height)")
    if t["interval"] <= 0:
        raise ConfigError(f"[tapping] interval = {t['interval']!r} is not allowed: taps = {t['taps']} need the rest "
                          "time between taps > 0 [s]")
    times = _tap_times(case)
    need = times[-1]  # the end of the last tap's rest
    if need > _total_steps(case) * _time_step(case) * (1 + 1e-9):
        raise ConfigError(f"[run] duration = {case['run']['duration']!r} is not allowed with [tapping] taps = "
                          f"{t['taps']}: the taps and the rest after the last end at {need:.6g} s (first tap at "
                          f"{times[0]:.6g} s, one every {times[1] - times[0]:.6g} s); give a duration of at least that")


def _check_walls(case):
    """A moving wall's numbers make a motion (a tap's lift and drop fit in its period), the floor stays at or
    above z = 0, and the floor and lid stay a particle apart over the run."""
    d, duration = case["domain"], case["run"]["duration"]
    reach = {}
    for wall in ("floor", "lid"):
        w = case[wall]
        m = w["motion"]
        need = {"velocity": ("speed",), "sinusoid": ("amplitude", "frequency"),
                "taps": ("amplitude", "frequency", "lift_time", "taps")}.get(m, ())
        for k in need:
            if not w[k]:
                raise ConfigError(f"[{wall}] {k} = {w[k]!r} is not allowed: motion = {m!r} needs {k} != 0")
        if m == "taps":
            g = abs(d["gravity"][2])
            if g == 0:
                raise ConfigError(f"[{wall}] motion = \"taps\" is not allowed without gravity along z: a tap drops "
                                  "the wall in free fall")
            cycle = w["lift_time"] + math.sqrt(2.0 * w["amplitude"] / g)
            if cycle > 1.0 / w["frequency"]:
                raise ConfigError(f"[{wall}] frequency = {w['frequency']!r} is not allowed: a tap (lift {w['lift_time']:g} "
                                  f"s and free fall from {w['amplitude']:g} m) takes {cycle:.4g} s, more than its period "
                                  f"1 / frequency = {1.0 / w['frequency']:.4g} s")
        stop = w.get("stop", "never")
        if stop != "never" and stop < w.get("start", 0.0):
            raise ConfigError(f"[{wall}] stop = {stop!r} is not allowed: before start = {w['start']!r}")
        reach[wall] = _reach_into(motion_of(case, wall), duration)
    if reach["floor"] < 0:
        raise ConfigError(f"[floor] speed = {case['floor']['speed']!r} is not allowed: the floor would go below z = 0 "
                          "(only up, into the domain)")
    gap = d["lz"] - reach["floor"] - max(reach["lid"], 0.0)
    if gap < 2 * _radii(case)[1]:
        raise ConfigError(f"[floor], [lid]: the motions are not allowed: within the run the floor and the lid would "
                          f"come {gap:.4g} m apart, less than a particle (2 r = {2 * _radii(case)[1]:.4g} m)")


def insertion_top_of(spec):
    """Top of the at-once insertion region [m]: the given z_max, or the top plate ("top")."""
    return spec.resolved.insertion_top


def particle_radii(spec):
    """(volume-equivalent radius, bounding radius, half size 'a' for the profile slabs) [m]."""
    r = spec.resolved
    return r.radius, r.bounding_radius, r.half_size


def factory_of(spec):
    """(z_low, z_high) of the stream factory region [m] (paper: 267 x 2a, top at the lid)."""
    if spec.resolved.factory is None:
        raise ValueError(f"insertion.kind = {spec['insertion']['kind']!r}: only a stream has a factory")
    return spec.resolved.factory


def particle_volume_of(spec):
    """The case's number-mean particle volume [m^3] (from the typed spec)."""
    return spec.resolved.particle_volume


def particle_mass_of(spec):
    """The case's number-mean particle mass [kg] (from the typed spec)."""
    return spec.resolved.particle_mass


def stream_interval_of(spec):
    """(time between batches [s], chunks between batches): the requested or automatic interval
    rounded to a whole number (>= 1) of chunks, since batches are inserted between chunks."""
    if spec.resolved.stream_interval is None:
        raise ValueError(f"insertion.kind = {spec['insertion']['kind']!r}: only a stream has an interval")
    return spec.resolved.stream_interval, spec.resolved.stream_interval_chunks


def rayleigh_time_of(spec):
    """The case's shortest Rayleigh time [s] (the time-step scale; from the typed spec)."""
    return spec.resolved.rayleigh_time


def time_step_of(spec):
    """The run's time step [s]: given, or dt_fraction x Rayleigh time."""
    return spec.resolved.dt


# -- the resolution, on the checked dict (before it is frozen) -------------------------------------
def _insertion_top(case):
    z_max = case["insertion"]["z_max"]
    return case["domain"]["lz"] if z_max == "top" else z_max


def _radii(case):
    """(volume-equivalent radius, bounding radius, half size) [m] the case's checks and reach use: the shape's
    own for one size; with a size distribution the mean-volume particle's radius and half size and the
    largest particle's bounding radius; with species the mixture's mean-volume radius, the number-weighted
    half size and the largest bounding radius of any species."""
    if not case.get("species"):
        return _species_radii(case)
    views = species_views(case)
    r_eq = (3.0 * _particle_volume(case) / (4.0 * math.pi)) ** (1.0 / 3.0)
    return (r_eq, max(_species_radii(v)[1] for v in views),
            sum(v.number_fraction * _species_radii(v)[2] for v in views))


def _species_radii(case):
    r_eq, r_b, half = nominal_radii_of(case)
    if case["particles"]["size_distribution"] == "mono":
        return r_eq, r_b, half
    dist = size_distribution_of(case)
    s_mean = (6.0 * dist.mean_volume / math.pi) ** (1.0 / 3.0) / (2.0 * r_eq)
    s_max = dist.support[1] / (2.0 * r_eq)
    return r_eq * s_mean, r_b * s_max, half * s_mean


def smallest_radius_of(case):
    """Volume-equivalent radius of the smallest particle that can be drawn [m] (the time step's)."""
    if case.get("species"):
        return min(smallest_radius_of(v) for v in species_views(case))
    if case["particles"]["size_distribution"] == "mono":
        return nominal_radii_of(case)[0]
    return 0.5 * size_distribution_of(case).support[0]


def nominal_radii_of(case):
    """(volume-equivalent radius, bounding radius, largest half-axis) [m] of the shape as the case gives it
    (a particle of size d is this shape scaled by d / (2 x the first))."""
    p = case["particles"]
    if p["shape"] == "sphere":
        r = p.get("radius", SPHERE_SCALE_RADIUS)  # sizes drawn: the unit their scale factors are of
        return r, r, r
    if p["shape"] == "clump":
        family = clump_geometry_of(p)
        return (3.0 * family.volume() / (4.0 * math.pi)) ** (1.0 / 3.0), family.bounding_radius(), 0.5 * p["edge"]
    args = (p["a"], p["b"], p["c"], p["n1"], p["n2"])
    return float(volume_equivalent_radius(*args)), float(bounding_radius(*args)), max(p["a"], p["b"], p["c"])


def clump_geometry_of(particles):
    """The clump family of a case's ``[particles]`` table: a cube of spheres_per_edge^3 spheres."""
    return pair_geometry("clump", **dict(zip(("offsets", "radii"),
                                             cube_template(particles["edge"], particles["spheres_per_edge"]))))


def _particle_volume(case):
    """The particle's volume [m^3]; with a size distribution or species the mean by number."""
    if case.get("species"):
        return sum(v.number_fraction * _particle_volume(v) for v in species_views(case))
    if case["particles"]["size_distribution"] != "mono":
        return size_distribution_of(case).mean_volume
    return 4.0 / 3.0 * math.pi * _radii(case)[0] ** 3


def _cross_checks(case):
    d, ins = case["domain"], case["insertion"]
    r = _radii(case)[1]  # the bounding radius sets the reach
    for v in species_views(case):
        m = v["material"]
        if m["d_max"] <= m["d_min"]:
            where = "[material]" if v.name is None else f"[[species]] {v.name!r} material"
            raise ConfigError(f"{where} d_max = {m['d_max']!r} is not allowed: must be > d_min = {m['d_min']!r}")
    reach = 2 * r + interaction_range(ForceModel(case["force_model"]["model"]), largest_d_max(case))
    reach += case["neighbors"]["skin"] * r
    for k in ("lx", "ly"):
        if d[k] < 2 * r:
            raise ConfigError(f"[domain] {k} = {d[k]!r} is not allowed: the box is smaller than a particle "
                              f"(diameter {2 * r!r} m)")
        if d[k] < 2 * reach:
            raise ConfigError(f"[domain] {k} = {d[k]!r} is not allowed: a periodic length must be at least twice "
                              f"the interaction reach 2r + D_max + skin = {reach:.4g} m, i.e. >= {2 * reach:.4g} m")
    if d["lz"] < 2 * r:
        raise ConfigError(f"[domain] lz = {d['lz']!r} is not allowed: the box is smaller than a particle "
                          f"(diameter {2 * r!r} m)")
    z_max = _insertion_top(case)
    if not (0 <= ins["z_min"] < z_max <= d["lz"]):
        raise ConfigError(f"[insertion] z_min = {ins['z_min']!r}, z_max = {ins['z_max']!r} is not allowed: "
                          f"need 0 <= z_min < z_max <= lz = {d['lz']!r}")
    if ins["kind"] == "stream":
        _check_stream(case)
    if case["run"]["dt"] != "auto":
        t_r = _rayleigh_time(case)
        if case["run"]["dt"] > 0.5 * t_r:
            raise ConfigError(f"[run] dt = {case['run']['dt']!r} is not allowed: above the stability limit "
                              f"0.5 x Rayleigh time = {0.5 * t_r:.4g} s")


FACTORY_PACKING_LIMIT = 0.2  # solid fraction of one batch in the factory above which placement is refused


def _factory(case):
    d, ins = case["domain"], case["insertion"]
    half = _radii(case)[2]
    h = min(267 * 2 * half, d["lz"]) if ins["factory_height"] == "auto" else ins["factory_height"]
    zc = d["lz"] - 0.5 * h if ins["factory_center"] == "top" else ins["factory_center"]
    return zc - 0.5 * h, zc + 0.5 * h


def _stream_interval(case):
    ins = case["insertion"]
    lo, hi = _factory(case)
    want = default_interval(hi - lo, ins["v_ad"], abs(case["domain"]["gravity"][2]) or 9.81) \
        if ins["interval"] == "auto" else float(ins["interval"])
    chunk_time = case["run"]["chunk_steps"] * _time_step(case)
    k = max(1, round(want / chunk_time))
    return k * chunk_time, k


def _check_stream(case):
    d, ins = case["domain"], case["insertion"]
    if ins["mass_flow_rate"] <= 0:
        raise ConfigError(f"[insertion] mass_flow_rate = {ins['mass_flow_rate']!r} is not allowed: stream insertion "
                          "needs a mass flow rate > 0 [kg/s]")
    lo, hi = _factory(case)
    r_b = _radii(case)[1]
    if lo < 0 or hi > d["lz"] * (1 + 1e-12) or hi - lo < 2 * r_b:
        raise ConfigError(f"[insertion] factory_center = {ins['factory_center']!r}, factory_height = "
                          f"{ins['factory_height']!r} is not allowed: the factory z in [{lo:.4g}, {hi:.4g}] m must lie "
                          f"in [0, lz = {d['lz']!r}] and be at least one particle (2 r = {2 * r_b:.4g} m) high")
    interval, _ = _stream_interval(case)
    volume = _particle_volume(case)
    per_batch = ins["mass_flow_rate"] * interval / _particle_mass(case)
    phi = per_batch * volume / (d["lx"] * d["ly"] * (hi - lo))
    if phi > FACTORY_PACKING_LIMIT:
        raise ConfigError(f"[insertion] interval = {ins['interval']!r} is not allowed: a batch every {interval:.4g} s "
                          f"({per_batch:.0f} particles) fills the factory to {phi:.3f} > {FACTORY_PACKING_LIMIT}; "
                          "use a shorter interval (or fewer chunk_steps), a taller factory or a lower mass flow rate")


def _total_steps(case):
    """Time steps that cover ``[run] duration``: duration / dt rounded up to a whole step (a duration
    within 1e-9 of a step of a whole number of steps is that number), at least one."""
    return max(1, math.ceil(case["run"]["duration"] / _time_step(case) - 1e-9))


def _check_run_length(case, stored=False):
    """A run must end: duration / dt at most ``[run] max_steps``; snapshots at most the chunks."""
    run = case["run"]
    dt = _time_step(case)
    steps = run["duration"] / dt  # a float: 1e300 s or a dt of 1e-157 s must not become a huge integer first
    if not steps <= run["max_steps"]:
        why = ("" if run["dt"] != "auto" else
               f" (dt = dt_fraction x Rayleigh time, {_rayleigh_time(case):.3g} s with [material] youngs_modulus = "
               f"{case['material']['youngs_modulus']!r} Pa and density = {case['material']['density']!r} kg/m^3)")
        raise ConfigError(f"[run] duration = {run['duration']!r} is not allowed: at dt = {dt:.4g} s it takes "
                          f"{steps:.3g} steps{why}, more than [run] max_steps = {run['max_steps']} (a run this "
                          "long would not end): shorten the duration, check the material, or raise max_steps "
                          "knowingly")
    chunks = -(-_total_steps(case) // run["chunk_steps"])
    if not stored and run["snapshots"] > chunks:
        raise ConfigError(f"[run] snapshots = {run['snapshots']!r} is not allowed: snapshots are taken between "
                          f"chunks and the run has {chunks} chunk(s) of chunk_steps = {run['chunk_steps']} steps; "
                          f"give at most {chunks} (or a smaller chunk_steps)")


def _check_placement(case):
    """Particles that cannot be placed are refused here, not at insertion: an at-once region filled beyond
    what random placement reaches, or a stream whose particles' solid volume exceeds the densest packing
    of the whole domain."""
    p, d, ins = case["particles"], case["domain"], case["insertion"]
    n, v = p["count"], _particle_volume(case)
    if ins["kind"] == "at_once":
        top = _insertion_top(case)
        phi = n * v / (d["lx"] * d["ly"] * (top - ins["z_min"]))
        if phi > RANDOM_PLACEMENT_LIMIT:
            most = int(RANDOM_PLACEMENT_LIMIT * d["lx"] * d["ly"] * (top - ins["z_min"]) / v)
            raise ConfigError(f"[particles] count = {n!r} is not allowed: {n} particles would fill {phi:.4g} of the "
                              f"at-once insertion region (z in [{ins['z_min']:.4g}, {top:.4g}] m), and random "
                              f"placement without overlap jams near {RANDOM_PLACEMENT_LIMIT}: at most ~{most} "
                              "particles here (fewer, a taller region or a larger box)")
        return
    densest = DENSEST_PACKING[p["shape"]]
    phi = n * v / (d["lx"] * d["ly"] * d["lz"])
    if phi > densest:
        raise ConfigError(f"[particles] count = {n!r} is not allowed: the solid volume of {n} particles would fill "
                          f"{phi:.4g} of the whole domain, more than the densest packing of the shape "
                          f"({densest:.3f}): fewer particles, a taller domain or a larger box")


def _particle_mass(case):
    """The mean particle mass by number [kg]."""
    if case.get("species"):
        return sum(v.number_fraction * _particle_mass(v) for v in species_views(case))
    return case["material"]["density"] * _particle_volume(case)


def largest_d_max(case):
    """The largest van der Waals cut-off D_max of the case's materials [m] (the non-bonded reach's)."""
    return max(v["material"]["d_max"] for v in species_views(case))


def _rayleigh_time(case):
    """Of the smallest sphere that makes contacts: the particle's volume-equivalent one, a clump's own spheres;
    with species the shortest of theirs."""
    if case.get("species"):
        return min(_rayleigh_time(v) for v in species_views(case))
    m, p = case["material"], case["particles"]
    r = min(clump_geometry_of(p).radii) if p["shape"] == "clump" else smallest_radius_of(case)
    return rayleigh_time(r, m["density"], m["youngs_modulus"], m["poisson_ratio"])


def _time_step(case):
    dt = case["run"]["dt"]
    return case["run"]["dt_fraction"] * _rayleigh_time(case) if dt == "auto" else float(dt)


def replace(spec: CaseSpec, values: dict) -> CaseSpec:
    """A new validated spec with ``{"section.key": value}`` changed (ConfigError naming a bad one)."""
    raw = spec.as_dict()
    for path, v in values.items():
        section, _, key = path.partition(".")
        if not key:
            raise ConfigError(f"{path!r} is not a case key: use section.key")
        set_key(raw, section, key, list(v) if isinstance(v, tuple) else v, repr(path))
    return validate(raw)


def set_key(raw: dict, section: str, key: str, value, what: str):
    """Set ``section.key`` of a raw case; a species' key is ``species.NAME.key`` or
    ``species.NAME.material.key`` (NAME its name, default species1, species2, ...)."""
    if section != "species":
        if not isinstance(raw.setdefault(section, {}), dict):
            raise ConfigError(f"{what}: [{section}] is not a table")
        raw[section][key] = value
        return
    name, _, rest = key.partition(".")
    tables = raw.get("species") if isinstance(raw.get("species"), list) else []
    found = [t for n, t in enumerate(tables, 1) if isinstance(t, dict) and t.get("name", f"species{n}") == name]
    if not found or not rest or rest == "material":
        names = [t.get("name", f"species{n}") for n, t in enumerate(tables, 1) if isinstance(t, dict)]
        raise ConfigError(f"{what} is not allowed: a species' key is species.NAME.key or species.NAME.material.key "
                          f"with NAME one of {names or 'the [[species]] names (the case has none)'}")
    if rest.startswith("material."):
        found[0].setdefault("material", {})[rest[len("material."):]] = value
    else:
        found[0][rest] = value


def parse_override(text: str):
    """'section.key=value' -> (section, key, value); value parsed as TOML, else kept as a string."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"--set {text!r} is not allowed: use section.key=value, e.g. material.surface_energy=0.004")
    path, value = text.split("=", 1)
    section, key = path.strip().split(".", 1)
    try:
        v = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        v = value.strip()
    return section, key, v


def load_case(path_or_text, overrides=(), is_text=False) -> CaseSpec:
    """Read, apply ``--set`` overrides and validate a case file."""
    if is_text:
        text = path_or_text
    else:
        try:
            with open(path_or_text, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise ConfigError(f"cannot read case file {path_or_text!r}: {exc.strerror}") from None
        try:
            text = data.decode("utf-8-sig")  # a byte-order mark (some Windows editors write one) is not TOML
        except UnicodeDecodeError as exc:
            raise ConfigError(f"case file {path_or_text!r} is not a TOML text file: byte {data[exc.start]:#04x} at "
                              f"offset {exc.start} is not UTF-8") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"case file {path_or_text if not is_text else '<text>'} is not valid TOML: {exc}") from None
    for o in overrides:
        section, key, v = parse_override(o)
        if not isinstance(v, str) and getattr(SCHEMA.get(section, {}).get(key), "kind", None) is str:
            v = o.split("=", 1)[1].strip()  # a text key takes the text as given: --set run.name=123 is "123"
        set_key(raw, section, key, v, f"--set {o!r}")
    return validate(raw, base_dir="." if is_text else os.path.dirname(os.path.abspath(path_or_text)))


def to_toml(case: dict) -> str:
    """Write a validated case back as TOML text (stored with every run)."""
    lines = []
    for section, keys in case.items():
        if section == "species":
            continue
        lines.append(f"[{section}]")
        for k, v in keys.items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    for table in case.get("species", ()):
        lines.append("[[species]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if k != "material"]
        lines += ["[species.material]"] + [f"{k} = {_toml_value(v)}" for k, v in table["material"].items()]
        lines.append("")
    return "\n".join(lines)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        if math.isnan(v):
            raise ValueError("a NaN cannot be written as a case value (validated cases hold none)")
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    return repr(v)


def reference_markdown() -> str:
    """The case-file reference as a Markdown table (for the README and ``jaxdem keys``)."""
    rows = ["| section | key | default | unit | meaning |", "|---|---|---|---|---|"]
    for section, keys in SCHEMA.items():
        for k, spec in keys.items():
            default = "required" if spec.default is REQUIRED else _toml_value(spec.default)
            rows.append(f"| [{section}] | {k} | {default} | {spec.unit} | {spec.doc} |")
    for k, spec in SPECIES_KEYS.items():
        rows.append(f"| [[species]] | {k} | {_toml_value(spec.default)} | {spec.unit} | {spec.doc} |")
    rows.append("| [[species]] | (particle keys) | as [particles] | | a species' shape keys (of the [particles] "
                "family) and size keys; [particles] then gives only the family, the count and the family's "
                "settings |")
    rows.append("| [[species]] | material | {} | | [species.material]: the species' values of [material] keys "
                "(the rest, and the walls' material, from [material]) |")
    return "\n".join(rows)


LEGACY_MARKERS = {("insertion", "z_max"): "top", ("insertion", "factory_center"): "top",
                  ("insertion", "factory_height"): "auto", ("analysis", "falling_z_min"): "auto",
                  ("analysis", "falling_z_max"): "auto"}  # runs written before 0.2 stored -1 for these defaults


def stored_case(toml_text: str, source="stored case") -> dict:
    """The validated case stored in a run.h5 or checkpoint (TOML written by ``to_toml``).

    Runs written by earlier versions stored -1 for the defaults that are words now
    (z_max = "top", ...): those are read as the words. ``ConfigError`` names ``source``."""
    try:
        raw = tomllib.loads(toml_text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: the stored case is not valid TOML: {exc}") from None
    for (section, key), word in LEGACY_MARKERS.items():
        v = raw.get(section, {}).get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v < 0:
            raw[section][key] = word
    particles = raw.get("particles", {})
    for other, keys in SHAPE_KEYS.items():  # earlier versions stored every particle key
        if other != particles.get("shape", "sphere"):
            for k in keys:
                particles.pop(k, None)
    try:
        return validate(raw, stored=True)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def case_differences(old: dict, new: dict):
    """[(section, key, old value, new value)] for every key whose value differs."""
    out = []
    for section in sorted(set(old) | set(new)):
        if section == "species":
            if thawed(old.get(section, ())) != thawed(new.get(section, ())):
                out.append((section, "tables", old.get(section, ()), new.get(section, ())))
            continue
        a, b = old.get(section, {}), new.get(section, {})
        for k in sorted(set(a) | set(b)):
            if a.get(k, "<unset>") != b.get(k, "<unset>"):
                out.append((section, k, a.get(k, "<unset>"), b.get(k, "<unset>")))
    return out


def check_resume(stored: dict, case: dict, source: str):
    """ConfigError unless ``case`` continues ``stored`` (the case in a checkpoint): the same case,
    except that ``[run] duration`` may be longer (continuing a run is the one change allowed)."""
    bad = []
    for section, key, was, now in case_differences(stored, case):
        if (section, key) == ("run", "duration") and now >= was:
            continue
        if section == "species":
            bad.append("the [[species]] tables differ")
            continue
        note = " (a resume may only make it longer)" if (section, key) == ("run", "duration") else ""
        bad.append(f"[{section}] {key} = {_shown(was)} there, {_shown(now)} now{note}")
    if bad:
        raise ConfigError(f"--resume: the case differs from the one in {source}: " + "; ".join(bad)
                          + ". A resumed run must be the same case; only a longer [run] duration may change, to "
                          "continue it. Start a new run with --force or another --out instead")


def _shown(v):
    return v if isinstance(v, str) and v == "<unset>" else _toml_value(v)
