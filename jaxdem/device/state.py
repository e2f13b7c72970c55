"""The particle state: a plain pytree with static shapes and an ``active`` mask.

Each shape family makes its particles (``shapes.sphere.make_spheres``, ``shapes.superquadric.make_superquadrics``,
``shapes.clump.ClumpGeometry.particles``).

Capacity N is fixed; particles not yet inserted have ``active = False``, sit
where they were parked and cost no force work (they are in no neighbour row).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.quaternion import quaternion_to_matrix

SPHERE = 0
SUPERQUADRIC = 1
CLUMP = 2  # the shape ids of ``shape_id``: which family's particle each is


@pytree_dataclass
class ParticleState:
    """Every particle slot (capacity N; ``active`` marks the inserted ones): kinematics, force and torque,
    size, mass, inertia, material and shape. SI units, noted per field."""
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
    shape_id: jnp.ndarray  # (N,) int (SPHERE, SUPERQUADRIC, CLUMP)
    shape: jnp.ndarray  # (N, 5) superquadric (a, b, c, n1, n2) [m, m, m, -, -]; spheres (r, r, r, 2, 2); clumps the
    # sphere of their volume, (r, r, r, 2, 2)
    bounding_radius: jnp.ndarray  # (N,) [m] radius of the enclosing centred sphere
    active: jnp.ndarray  # (N,) bool

    @property
    def capacity(self):
        """N, the number of particle slots (active or not)."""
        return self.position.shape[0]


def particle_state(position, shape_id, radius, mass, inertia, shape, bounding_radius, velocity=None,
                   orientation=None, active=None, material_id=None) -> ParticleState:
    """A ParticleState at rest unless given (what each family's factory fills in): per-particle values may
    be scalars or (N, ...) arrays (inertia (3,) or (N, 3), shape (5,) or (N, 5)); orientation: identity,
    active: all, material_id: 0 unless given."""
    position = np.asarray(position, dtype=np.float64)
    n = position.shape[0]

    def rows(x, width=None):
        x = np.asarray(x, dtype=np.float64)
        return jnp.asarray(np.broadcast_to(x, (n,) if width is None else (n, width)).copy())
    velocity = np.zeros((n, 3)) if velocity is None else np.asarray(velocity, dtype=np.float64)
    if orientation is None:
        orientation = np.zeros((n, 4)); orientation[:, 0] = 1.0
    active = np.ones(n, bool) if active is None else np.asarray(active, dtype=bool)
    material_id = np.zeros(n, np.int32) if material_id is None else np.asarray(material_id, np.int32)
    return ParticleState(
        position=jnp.asarray(position), velocity=jnp.asarray(velocity),
        orientation=jnp.asarray(np.asarray(orientation, dtype=np.float64)), angular_velocity=jnp.zeros((n, 3)),
        force=jnp.zeros((n, 3)), torque=jnp.zeros((n, 3)), radius=rows(radius), mass=rows(mass),
        inertia=rows(inertia, 3), material_id=jnp.asarray(material_id), shape_id=jnp.full((n,), shape_id, jnp.int32),
        shape=rows(shape, 5), bounding_radius=rows(bounding_radius), active=jnp.asarray(active))


def random_orientations(n, rng):
    """n uniformly distributed unit quaternions (w, x, y, z)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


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
