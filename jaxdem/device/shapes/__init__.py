"""Particle shape families, one file each, registered by name (registry.py):

sphere.py        spheres: centre-distance contacts, no pair state, isotropic rotation
superquadric.py  superquadrics (paper Eq. 4): closed-form volume and inertia, the midway-point contact
                 solve with a warm start and gap bound per pair, rigid-body rotation
clump.py         multi-sphere clumps: rigid bodies of K spheres, K^2 sphere contacts per pair

A family file holds the family's particles (its factory, volume, inertia, bounding radius), its pair
and wall geometry, its pair-state width and its statistics (``contact/geometry.py`` lists what a
family declares). Adding a family is one file here, imported below, plus its tests.
"""
import jaxdem.device.shapes.sphere  # noqa: F401  (each family file registers itself)
import jaxdem.device.shapes.superquadric  # noqa: F401
import jaxdem.device.shapes.clump  # noqa: F401
from jaxdem.device.shapes.registry import geometry_names, pair_geometry  # noqa: F401
