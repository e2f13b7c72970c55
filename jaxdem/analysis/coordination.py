"""Coordination numbers by touching bounding spheres (paper §4.1.1), periodic in x and y."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def coordination_numbers(position, bounding_radius, lx, ly, tolerance=1e-3, active=None):
    """Number of particles whose bounding spheres touch each particle's (gap <= tolerance x r).

    Overlapping or touching bounding spheres count; returns an int array over the
    (active) particles.
    """
    position = np.asarray(position, float)
    r = np.broadcast_to(np.asarray(bounding_radius, float), (len(position),))
    if active is not None:
        act = np.asarray(active, bool)
        position, r = position[act], r[act]
    if len(position) == 0:
        return np.zeros(0, int)
    zmin = position[:, 2].min()
    pts = position - np.array([0.0, 0.0, zmin])
    pts[:, 0] %= lx
    pts[:, 1] %= ly
    box = [lx, ly, 4 * (np.ptp(position[:, 2]) + 4 * r.max()) + 1.0]
    tree = cKDTree(pts, boxsize=box)
    reach = 2 * r.max() * (1 + tolerance)
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros(len(pts), int)
    d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    d[:, 1] -= ly * np.round(d[:, 1] / ly)
    touch = np.linalg.norm(d, axis=1) <= (r[pairs[:, 0]] + r[pairs[:, 1]]) * (1 + tolerance)
    p = pairs[touch]
    return np.bincount(p.ravel(), minlength=len(pts))


def coordination_histogram(numbers, max_z=12):
    """Frequency of each coordination number 0..max_z (fractions summing to 1)."""
    numbers = np.asarray(numbers, int)
    counts = np.bincount(np.minimum(numbers, max_z), minlength=max_z + 1).astype(float)
    return counts / max(counts.sum(), 1.0)
