"""Contact geometry of spheres: with each other and with the flat plates.

For a pair, n is the unit vector from i to j, the overlap is
delta = r_i + r_j - |x_j - x_i| (negative when apart), and the contact point
(or, when apart, the midway point between the surfaces) lies at
x_i + (r_i - delta/2) n. The lever arms run from each centre to that point.
"""
import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass
from jaxdem.device.small_vectors import dot


@pytree_dataclass
class ContactGeometry:
    overlap: jnp.ndarray  # (P,) [m], > 0 in contact
    normal: jnp.ndarray  # (P, 3) unit, from i towards j (or towards the plate)
    arm_i: jnp.ndarray  # (P, 3) [m] centre of i -> contact (midway) point
    arm_j: jnp.ndarray  # (P, 3) [m] centre of j -> contact point (zeros for a plate)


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
