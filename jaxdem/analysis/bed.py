"""The settled bed: particles linked to the bottom plate through touching bounding spheres.

A particle touches the plate when its bounding sphere reaches it; the bed is
every connected component of the touching graph that holds such a particle.
Particles (and clusters) still falling are not linked to it, so the bed height
is that of the deposit, not of the highest particle in the air.
"""
from __future__ import annotations

import numpy as np

from jaxdem.analysis.clusters import connected_components
from jaxdem.analysis.coordination import touching_pairs


def bed_mask(position, bounding_radius, lx, ly, z_bottom=0.0, tolerance=0.05, pairs=None):
    """Boolean mask of the particles in the bed (linked to the bottom plate).

    tolerance: bounding spheres within (1 + tolerance)(r_i + r_j) touch, and a particle
    touches the plate when z - r <= z_bottom + tolerance r.
    pairs: touching pairs if already computed (``touching_pairs`` with this tolerance).
    """
    position = np.asarray(position, float)
    r = np.broadcast_to(np.asarray(bounding_radius, float), (len(position),))
    if len(position) == 0:
        return np.zeros(0, bool)
    if pairs is None:
        pairs = touching_pairs(position, r, lx, ly, tolerance)
    labels = connected_components(len(position), pairs)
    on_plate = position[:, 2] - r <= z_bottom + tolerance * r
    return np.isin(labels, np.unique(labels[on_plate]))
