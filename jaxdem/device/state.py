"""The particle state: a plain pytree with static shapes and an ``active`` mask.

Capacity N is fixed; particles not yet inserted have ``active = False``, sit
where they were parked and cost no force work (they are in no neighbour row).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.materials import sphere_mass, sphere_moment_of_inertia
from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.shapes.superquadric import (
    bounding_radius,
    superquadric_inertia,
    superquadric_volume,
    volume_equivalent_radius,
)

SPHERE = 0
SUPERQUADRIC = 1


@pytree_dataclass
class ParticleState:
    position: jnp.ndarray  # (N, 3) [m]
    velocity: jnp.ndarray  # (N, 3) [m/s]
    orientation: jnp.ndarray  # (N, 4) unit quaternion (w, x, y, z), body -> lab
    angular_velocity: jnp.ndarray  # (N, 3) [rad/s], lab frame
    force: jnp.ndarray  # (N, 3) [N] at the current positions
    torque: jnp.ndarray  # (N, 3) [N m], lab frame
    radius: jnp.ndarray  # (N,) [m] volume-equivalent radius
    mass: jnp.ndarray  # (N,) [kg]
    inertia: jnp.ndarray  # (N, 3) [kg m^2] principal moments (body frame)
    material_id: jnp.ndarray  # (N,) int
    shape_id: jnp.ndarray  # (N,) int (SPHERE, SUPERQUADRIC)
    shape: jnp.ndarray  # (N, 5) superquadric (a, b, c, n1, n2) [m, m, m, -, -]; spheres (r, r, r, 2, 2)
    bounding_radius: jnp.ndarray  # (N,) [m] radius of the enclosing centred sphere
    active: jnp.ndarray  # (N,) bool

    @property
    def capacity(self):
        return self.position.shape[0]


def make_spheres(position, radius, density, velocity=None, active=None, material_id=None):
    """A ParticleState of spheres; radius and density may be scalars or (N,) arrays."""
    position = np.asarray(position, dtype=np.float64)
    n = position.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()
    mass = np.asarray(sphere_mass(radius, np.asarray(density, dtype=np.float64)))
    inertia = np.repeat(np.asarray(sphere_moment_of_inertia(radius, mass))[:, None], 3, axis=1)
    velocity = np.zeros((n, 3)) if velocity is None else np.asarray(velocity, dtype=np.float64)
    active = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool)
    material_id = np.zeros(n, np.int32) if material_id is None else np.asarray(material_id, np.int32)
    q = np.zeros((n, 4)); q[:, 0] = 1.0
    return ParticleState(
        position=jnp.asarray(position), velocity=jnp.asarray(velocity),
        orientation=jnp.asarray(q), angular_velocity=jnp.zeros((n, 3)),
        force=jnp.zeros((n, 3)), torque=jnp.zeros((n, 3)),
        radius=jnp.asarray(radius), mass=jnp.asarray(mass), inertia=jnp.asarray(inertia),
        material_id=jnp.asarray(material_id), shape_id=jnp.full((n,), SPHERE, jnp.int32),
        shape=jnp.asarray(np.column_stack([radius, radius, radius, np.full(n, 2.0), np.full(n, 2.0)])),
        bounding_radius=jnp.asarray(radius), active=jnp.asarray(active))


def random_orientations(n, rng):
    """n uniformly distributed unit quaternions (w, x, y, z)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def make_superquadrics(position, shape, density, velocity=None, orientation=None, active=None, material_id=None):
    """A ParticleState of superquadrics; shape = (a, b, c, n1, n2), one row or (N, 5).

    ``radius`` holds the volume-equivalent radius (used for R*, paper §2.2); mass and
    principal inertia come from the closed forms in shapes/superquadric.py.
    """
    position = np.asarray(position, dtype=np.float64)
    n = position.shape[0]
    shape = np.broadcast_to(np.asarray(shape, dtype=np.float64), (n, 5)).copy()
    a, b, c, n1, n2 = shape.T
    if np.any(shape[:, 3:] < 2.0):
        raise ValueError(f"superquadric blockiness n1, n2 = {shape[:, 3:].min()} is not allowed: must be >= 2 "
                         "(convex shapes)")
    mass = density * np.asarray(superquadric_volume(a, b, c, n1, n2))
    inertia = np.asarray(superquadric_inertia(a, b, c, n1, n2, density))
    velocity = np.zeros((n, 3)) if velocity is None else np.asarray(velocity, dtype=np.float64)
    if orientation is None:
        orientation = np.zeros((n, 4)); orientation[:, 0] = 1.0
    active = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool)
    material_id = np.zeros(n, np.int32) if material_id is None else np.asarray(material_id, np.int32)
    return ParticleState(
        position=jnp.asarray(position), velocity=jnp.asarray(velocity),
        orientation=jnp.asarray(np.asarray(orientation, dtype=np.float64)), angular_velocity=jnp.zeros((n, 3)),
        force=jnp.zeros((n, 3)), torque=jnp.zeros((n, 3)),
        radius=jnp.asarray(np.asarray(volume_equivalent_radius(a, b, c, n1, n2))), mass=jnp.asarray(mass),
        inertia=jnp.asarray(inertia), material_id=jnp.asarray(material_id),
        shape_id=jnp.full((n,), SUPERQUADRIC, jnp.int32), shape=jnp.asarray(shape),
        bounding_radius=jnp.asarray(np.asarray(bounding_radius(a, b, c, n1, n2))), active=jnp.asarray(active))


def kinetic_energy(particles) -> float:
    """Translational + rotational kinetic energy of the active particles [J]:
    sum m v^2/2 + omega_b . I omega_b / 2 with omega_b the body-frame angular velocity."""
    p = particles
    act = np.asarray(p.active)
    m = np.asarray(p.mass)[act]
    tr = 0.5 * np.sum(m[:, None] * np.asarray(p.velocity)[act] ** 2)
    R = np.asarray(quaternion_to_matrix(p.orientation))[act]
    w_body = np.einsum("nji,nj->ni", R, np.asarray(p.angular_velocity)[act])  # principal axes
    rot = 0.5 * np.sum(np.asarray(p.inertia)[act] * w_body**2)
    return float(tr + rot)
