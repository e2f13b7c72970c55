"""The sphere family: its particles, and its contact geometry with each other and with the walls.

For a pair, n is the unit vector from i to j, the overlap is
delta = r_i + r_j - |x_j - x_i| (negative when apart), and the contact point
(or, when apart, the midway point between the surfaces) lies at
x_i + (r_i - delta/2) n. The lever arms run from each centre to that point.
Spheres carry no pair state and rotate with an isotropic inertia.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxdem.device.contact.geometry import ContactGeometry, NoStats, PairPass
from jaxdem.device.materials import sphere_mass, sphere_moment_of_inertia
from jaxdem.device.shapes.registry import ShapeKey, register_geometry
from jaxdem.device.small_vectors import dot
from jaxdem.device.state import SPHERE, particle_state


def make_spheres(position, radius, density, velocity=None, active=None, material_id=None):
    """A ParticleState of spheres; radius and density may be scalars or (N,) arrays."""
    position = np.asarray(position, dtype=np.float64)
    n = position.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()
    mass = np.asarray(sphere_mass(radius, np.asarray(density, dtype=np.float64)))
    inertia = np.repeat(np.asarray(sphere_moment_of_inertia(radius, mass))[:, None], 3, axis=1)
    shape = np.column_stack([radius, radius, radius, np.full(n, 2.0), np.full(n, 2.0)])
    return particle_state(position, SPHERE, radius, mass, inertia, shape, radius, velocity=velocity, active=active,
                          material_id=material_id)


def sphere_sphere(displacement, r_i, r_j):
    """Geometry from d = x_j - x_i (minimum image) and the radii."""
    dist2 = dot(displacement, displacement)
    ok = dist2 > 0
    dist = jnp.where(ok, jnp.sqrt(jnp.where(ok, dist2, 1.0)), 0.0)
    normal = jnp.where(ok[..., None], displacement / jnp.where(ok, dist, 1.0)[..., None], 0.0)
    overlap = r_i + r_j - dist
    arm_i = (r_i - 0.5 * overlap)[..., None] * normal
    arm_j = -(r_j - 0.5 * overlap)[..., None] * normal
    return ContactGeometry(overlap=overlap, normal=normal, arm_i=arm_i, arm_j=arm_j)


def sphere_plate(z, r, z_plate, facing_up):
    """Sphere against a horizontal plate at z_plate.

    facing_up=True: bottom plate (particles above it), normal (0, 0, -1).
    facing_up=False: top plate (particles below it), normal (0, 0, +1).
    """
    if facing_up:
        overlap = r - (z - z_plate)
        nz = -1.0
    else:
        overlap = r - (z_plate - z)
        nz = 1.0
    normal = jnp.zeros(z.shape + (3,)).at[..., 2].set(nz)
    arm_i = (r - 0.5 * overlap)[..., None] * normal
    return ContactGeometry(overlap=overlap, normal=normal, arm_i=arm_i, arm_j=jnp.zeros_like(arm_i))


def sphere_plane(x, r, point, normal):
    """Sphere against a plane through ``point`` with the unit ``normal`` pointing to the sphere's side."""
    overlap = r - dot(x - point, normal)
    n = jnp.broadcast_to(-normal, x.shape)  # from the sphere towards the plane
    arm_i = (r - 0.5 * overlap)[..., None] * n
    return ContactGeometry(overlap=overlap, normal=n, arm_i=arm_i, arm_j=jnp.zeros_like(arm_i))


@dataclasses.dataclass(frozen=True)
class SphereGeometry:
    """The sphere family: every listed pair by its centre distance, no pair state."""

    CASE_KEYS = {"radius": ShapeKey(float, 1.82e-6, "sphere radius (spheres only)", ("positive",), "m")}
    name: str = "sphere"
    pair_state: int = 0
    rigid_rotation: bool = False
    tracks_motion: bool = False
    buffered: bool = False
    contacts_per_pair: int = 1
    contacts_per_body: int = 1
    xla_default_emitters = False  # the LLVM-IR emitters compile it faster and run it as fast (device/compiler.py)

    def pairs(self, particles, i, j, d, valid, state, motion=None, reach=0.0, near_capacity=0, batch_axis=None,
              staged=True, precision="double") -> PairPass:
        """The sphere-sphere geometry of the listed pairs in closed form (``PairPass``; no pair state, no statistics;
        in float64 whatever the ``precision``: it costs a few operations a pair)."""
        p = particles
        return PairPass(slot=None, ok=valid, geometry=sphere_sphere(d, p.radius[i], p.radius[j]), state=state,
                        stats=NoStats(), overflow=jnp.asarray(False))

    def empty_stats(self):
        """No statistics (``NoStats``): sphere contacts are solved in closed form."""
        return NoStats()

    def reduce_stats(self, stats, axis):
        """The statistics as they are (there are none to sum over a batch or devices)."""
        return stats

    def wall_radius(self, particles):
        """(N,) the radius [m] a wall's van der Waals and contact laws see: the sphere's radius."""
        return particles.radius

    def plate(self, particles, z_plate, facing_up) -> ContactGeometry:
        """Each sphere against the horizontal plate at z_plate [m] (``facing_up``: the floor)."""
        return sphere_plate(particles.position[:, 2], particles.radius, z_plate, facing_up)

    def plane(self, particles, point, normal) -> ContactGeometry:
        """Each sphere against the plane through ``point`` [m] with unit ``normal`` into the box."""
        return sphere_plane(particles.position, particles.radius, point, normal)

    def unsupported(self, shape_id, shape):
        """Why these particles do not fit this family (None: they do)."""
        if np.any(np.asarray(shape_id) != 0):
            return ("a sphere engine got superquadric particles; build it with the superquadric geometry "
                    "(pair_geometry('superquadric'), or [particles] shape = \"superquadric\")")
        return None


register_geometry("sphere", SphereGeometry)
