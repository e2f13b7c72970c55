"""What a shape family hands the force pass: the ContactGeometry of each contact and the PairPass over
the neighbour list. The families themselves live one file each under ``jaxdem/device/shapes/``
(registered by name in ``shapes/registry.py``).

A shape family (``shapes.sphere.SphereGeometry``, ``shapes.superquadric.SuperquadricGeometry``,
``shapes.clump.ClumpGeometry``) is a frozen, hashable object: part of the compiled settings, like the
force model. It declares

    name            the ``[particles] shape`` it serves
    pair_state      doubles of state each listed pair carries across steps and neighbour rebuilds
                    (0 for spheres; the midway-point warm start and gap bound for superquadrics)
    rigid_rotation  True: bodies need the rigid-body rotation with a general inertia tensor (False: they
                    turn as isotropic bodies, by the exact rotation of omega dt)
    tracks_motion   True: the pair pass wants each body's surface motion bound of this step
    buffered        True: the pass compacts the pairs in range into a buffer of ``near_capacity`` slots
    contacts_per_pair  contacts of one listed pair (1; K^2 for clumps of K spheres): each has its own
                    tangential spring, the pair's springs a row of 3 contacts_per_pair doubles
    contacts_per_body  contacts of one body with one wall (1; K for clumps)
    xla_default_emitters  True: its step runs faster compiled with XLA's default CPU fusion emitters
                    than with the LLVM-IR ones jaxdem compiles with otherwise (``jaxdem.device.compiler``)

and provides ``pairs(...) -> PairPass`` (the geometry of the listed pairs that may interact),
``plate(particles, z_plate, facing_up)`` and ``plane(particles, point, normal) -> ContactGeometry``
(a wall: contacts_per_body per particle, particle-major), ``wall_radius(particles)`` (the radius
each wall contact's R* is made of), ``empty_stats()`` (its statistics pytree at t = 0),
``reduce_stats(stats, axis)`` (over the devices of a decomposition), ``unsupported(shape_id, shape)``
(why particles do not fit it) and, when buffered, ``buffer_need(stats)`` (the pairs its buffer must
hold). A family may hold particles of other families (the superquadric family also takes spheres:
mixed runs).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass


@pytree_dataclass
class ContactGeometry:
    """The shape family's answer for each pair: overlap delta [m] (> 0 in contact), unit normal from i
    towards j, and the arms [m] from each centre to the contact point (the moment arms of the torques)."""
    overlap: jnp.ndarray  # (P,) [m], > 0 in contact
    normal: jnp.ndarray  # (P, 3) unit, from i towards j (or towards the plate)
    arm_i: jnp.ndarray  # (P, 3) [m] centre of i -> contact (midway) point
    arm_j: jnp.ndarray  # (P, 3) [m] centre of j -> contact point (zeros for a plate)


def select(mask, a: ContactGeometry, b: ContactGeometry) -> ContactGeometry:
    """a where mask, else b (mask over pairs)."""
    m = mask[..., None]
    return ContactGeometry(overlap=jnp.where(mask, a.overlap, b.overlap), normal=jnp.where(m, a.normal, b.normal),
                           arm_i=jnp.where(m, a.arm_i, b.arm_i), arm_j=jnp.where(m, a.arm_j, b.arm_j))


class PairPass(NamedTuple):
    """What a shape family's pair pass returns.

    slot: (Q,) indices into the pair list of the pairs computed (None: the whole list, in order);
    ok: (Q,) real pairs among them; geometry: their ContactGeometry; state: every listed pair's new
    pair state (P, pair_state); stats: the family's statistics of the pass (its own pytree, kept in the
    state as ``SimState.pair_stats``: ``NoStats`` for spheres, the midway solve's counters for
    superquadrics); overflow: the family's pair buffer was too small (False for unbuffered families);
    radius: (r_i, r_j) of each contact for its R* (None: the particles' ``radius``; a clump's contacts
    are those of its spheres). With ``contacts_per_pair`` C > 1 the pass returns C contacts per listed
    pair, pair-major, and slot None.
    """
    slot: object
    ok: jnp.ndarray
    geometry: ContactGeometry
    state: jnp.ndarray
    stats: object
    overflow: jnp.ndarray
    radius: object = None


@pytree_dataclass
class NoStats:
    """The statistics of a family that keeps none (no leaves)."""
