"""The shape families by name: each family file registers its class here (``register_geometry``) and
``pair_geometry(name, **options)`` builds one; the family files are imported by ``jaxdem.device.shapes``."""
from __future__ import annotations

_FAMILIES = {}


def register_geometry(name: str, family) -> None:
    """Make a shape family (a class whose instances are pair geometries) known as ``name``."""
    if name in _FAMILIES:
        raise ValueError(f"a shape family named {name!r} is registered already")
    _FAMILIES[name] = family


def geometry_names():
    return tuple(sorted(_FAMILIES))


def pair_geometry(name: str, **options):
    """The pair geometry of the shape family ``name`` (options: the family's, e.g. shape_exponent for
    superquadrics, offsets and radii for clumps)."""
    if name not in _FAMILIES:
        raise ValueError(f"particle shape {name!r} is not a registered shape family; allowed: "
                         f"{', '.join(geometry_names())}")
    return _FAMILIES[name](**options)
