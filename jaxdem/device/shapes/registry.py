"""The shape families by name: each family file registers its class here (``register_geometry``) and
``pair_geometry(name, **options)`` builds one; the family files are imported by ``jaxdem.device.shapes``."""
from __future__ import annotations

from typing import NamedTuple

_FAMILIES = {}


class ShapeKey(NamedTuple):
    """A ``[particles]`` case key a family reads: its type, default, description, unit and what is allowed,
    as data (``check``: ("positive",), ("in", lo, hi) for lo <= v <= hi, ("int_in", lo, hi) or
    ("one_of", options)); the host's case schema is made of these (``jaxdem.host.config``). ``of_particle``:
    the key describes the particles (each ``[[species]]`` table may give its own), not a setting of the run's
    family (as the superquadric ``stragglers``)."""
    kind: type
    default: object
    doc: str
    check: tuple
    unit: str = ""
    of_particle: bool = True


def register_geometry(name: str, family) -> None:
    """Make a shape family (a class whose instances are pair geometries) known as ``name``."""
    if name in _FAMILIES:
        raise ValueError(f"a shape family named {name!r} is registered already")
    _FAMILIES[name] = family


def geometry_names():
    """The registered shape family names, sorted (``[particles] shape`` allows these)."""
    return tuple(sorted(_FAMILIES))


def case_keys():
    """{family name: {key: ShapeKey}} of every registered family, in registration order (a family's
    ``CASE_KEYS``: the keys only its particles read)."""
    return {name: dict(getattr(family, "CASE_KEYS", {})) for name, family in _FAMILIES.items()}


def pair_geometry(name: str, **options):
    """The pair geometry of the shape family ``name`` (options: the family's, e.g. shape_exponent for
    superquadrics, offsets and radii for clumps)."""
    if name not in _FAMILIES:
        raise ValueError(f"particle shape {name!r} is not a registered shape family; allowed: "
                         f"{', '.join(geometry_names())}")
    return _FAMILIES[name](**options)
