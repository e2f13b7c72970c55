"""Contact geometry as a pluggable pair: the ContactGeometry every shape returns, the pair pass a
shape family runs over the neighbour list, and the registry of shape families by name.

A shape family (``geometry_sphere.SphereGeometry``, ``geometry_superquadric.SuperquadricGeometry``)
is a frozen, hashable object: part of the compiled settings, like the force model. It declares

    name            the ``[particles] shape`` it serves
    pair_state      doubles of state each listed pair carries across steps and neighbour rebuilds
                    (0 for spheres; the midway-point warm start and gap bound for superquadrics)
    rigid_rotation  True: bodies need the rigid-body rotation with a general inertia tensor
    tracks_motion   True: the pair pass wants each body's surface motion bound of this step
    buffered        True: the pass compacts the pairs in range into a buffer of ``near_capacity`` slots

and provides ``pairs(...) -> PairPass`` (the geometry of the listed pairs that may interact),
``plate(particles, z_plate, facing_up)`` and ``plane(particles, point, normal) -> ContactGeometry``
(a wall), ``empty_stats()`` (its statistics pytree at t = 0), ``reduce_stats(stats, axis)`` (over the
devices of a decomposition) and, when buffered, ``buffer_need(stats)`` (the pairs its buffer must hold).
A family may hold particles of other families (the superquadric family also takes spheres: mixed runs).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxdem.device._pytree import pytree_dataclass


@pytree_dataclass
class ContactGeometry:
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
    superquadrics); overflow: the family's pair buffer was too small (False for unbuffered families).
    """
    slot: object
    ok: jnp.ndarray
    geometry: ContactGeometry
    state: jnp.ndarray
    stats: object
    overflow: jnp.ndarray


@pytree_dataclass
class NoStats:
    """The statistics of a family that keeps none (no leaves)."""


_FAMILIES = {}


def register_geometry(name: str, family) -> None:
    """Make a shape family (a class whose instances are pair geometries) known as ``name``."""
    if name in _FAMILIES:
        raise ValueError(f"a shape family named {name!r} is registered already")
    _FAMILIES[name] = family


def geometry_names():
    return tuple(sorted(_FAMILIES))


def pair_geometry(name: str, **options):
    """The pair geometry of the shape family ``name`` (options: the family's, e.g. shape_exponent). The
    families register themselves when ``jaxdem.device.contact`` is imported (its ``__init__``)."""
    if name not in _FAMILIES:
        raise ValueError(f"particle shape {name!r} is not a registered shape family; allowed: "
                         f"{', '.join(geometry_names())}")
    return _FAMILIES[name](**options)
