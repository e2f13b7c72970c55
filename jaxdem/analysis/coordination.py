"""Coordination numbers by touching bounding spheres (paper §4.1.1), periodic in x and y."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def touching_pairs(position, bounding_radius, lx, ly, tolerance=1e-3):
    """(P, 2) index pairs i < j whose bounding spheres touch or overlap:
    |x_i - x_j| <= (r_i + r_j)(1 + tolerance), minimum image in x and y."""
    position = np.asarray(position, float)
    r = np.broadcast_to(np.asarray(bounding_radius, float), (len(position),))
    if len(position) < 2:
        return np.zeros((0, 2), int)
    pts = position - np.array([0.0, 0.0, position[:, 2].min()])
    pts[:, 0] %= lx
    pts[:, 1] %= ly
    box = [lx, ly, 4 * (np.ptp(position[:, 2]) + 4 * r.max()) + 1.0]
    tree = cKDTree(pts, boxsize=box)
    pairs = tree.query_pairs(2 * r.max() * (1 + tolerance), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), int)
    d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    d[:, 1] -= ly * np.round(d[:, 1] / ly)
    touch = np.linalg.norm(d, axis=1) <= (r[pairs[:, 0]] + r[pairs[:, 1]]) * (1 + tolerance)
    return np.sort(pairs[touch], axis=1)


def coordination_numbers(position, bounding_radius, lx, ly, tolerance=1e-3, active=None):
    """Number of particles whose bounding spheres touch each particle's (gap <= tolerance x (r_i + r_j)).

    Returns an int array over the (active) particles.
    """
    position = np.asarray(position, float)
    r = np.broadcast_to(np.asarray(bounding_radius, float), (len(position),))
    if active is not None:
        act = np.asarray(active, bool)
        position, r = position[act], r[act]
    pairs = touching_pairs(position, r, lx, ly, tolerance)
    return np.bincount(pairs.ravel(), minlength=len(position))


def coordination_histogram(numbers, max_z=12):
    """Frequency of each coordination number 0..max_z (fractions summing to 1)."""
    numbers = np.asarray(numbers, int)
    counts = np.bincount(np.minimum(numbers, max_z), minlength=max_z + 1).astype(float)
    return counts / max(counts.sum(), 1.0)
