"""Particle insertion: random, overlap-free placement (at-once insertion, paper §4.1).

Positions are drawn uniformly in a region and accepted only when the new
sphere (radius r plus a clearance) overlaps neither a plate nor any placed
particle, periodic images in x and y included. Candidates are tested in
batches against a periodic k-d tree, so placing 10^5 particles takes seconds.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from jaxdem.domain import Domain


class InsertionError(RuntimeError):
    """Raised when the requested particles cannot be placed (how many, where)."""


def _tree(points, domain: Domain, pad):
    # periodic in x, y; z made non-periodic by a box much taller than the points
    box = [domain.lx, domain.ly, 4.0 * (domain.height + pad) + 1.0]
    shifted = points.copy()
    shifted[:, 2] -= domain.z_bottom - pad
    return cKDTree(shifted, boxsize=box), domain.z_bottom - pad


def random_positions(domain: Domain, n: int, radius: float, z_min: float, z_max: float, rng,
                     existing=None, clearance=0.0, max_attempts_factor=200):
    """n non-overlapping sphere centres [m] in [0, Lx) x [0, Ly) x [z_min + r, z_max - r].

    existing: (K, 3) centres already in the domain (same radius) to avoid too.
    Raises InsertionError naming how many could not be placed and where.
    """
    r = float(radius)
    d_min = 2.0 * r + clearance
    lo = max(z_min, domain.z_bottom) + r + 0.5 * clearance
    hi = min(z_max, domain.z_top) - r - 0.5 * clearance
    if hi < lo:
        raise InsertionError(f"insertion region z in [{z_min}, {z_max}] m is thinner than a particle (2r = {2*r} m)")
    placed = np.zeros((0, 3)) if existing is None else np.asarray(existing, dtype=np.float64).reshape(-1, 3)
    n_existing = len(placed)
    attempts, batch = 0, max(64, n // 4)
    while len(placed) - n_existing < n and attempts < max_attempts_factor * n:
        need = n - (len(placed) - n_existing)
        m = min(max(batch, 2 * need), 200000)
        cand = np.column_stack([rng.uniform(0, domain.lx, m), rng.uniform(0, domain.ly, m), rng.uniform(lo, hi, m)])
        attempts += m
        if len(placed):
            tree, z0 = _tree(placed, domain, d_min)
            c = cand.copy(); c[:, 2] -= z0
            dist, _ = tree.query(c, k=1, distance_upper_bound=d_min)
            cand = cand[~(dist < d_min)]
        # resolve conflicts inside the batch: greedily keep a candidate if no kept one is closer than d_min
        if len(cand):
            tree, z0 = _tree(cand, domain, d_min)
            pairs = tree.query_pairs(d_min, output_type="ndarray")
            keep = np.ones(len(cand), bool)
            if len(pairs):
                # drop the later member of each conflicting pair (a valid, if conservative, choice)
                keep[np.unique(pairs.max(axis=1))] = False
            cand = cand[keep][:need]
            placed = np.vstack([placed, cand])
    got = len(placed) - n_existing
    if got < n:
        volume = domain.lx * domain.ly * (hi - lo + 2 * r)
        phi = (n_existing + n) * 4 / 3 * math.pi * r**3 / volume
        raise InsertionError(
            f"could place only {got} of {n} particles in z in [{z_min:.4g}, {z_max:.4g}] m "
            f"(target packing fraction {phi:.3f}; random sequential placement jams near 0.38)")
    return placed[n_existing:]


def at_once_velocities(n, v_ad, v_vf, rng):
    """Initial velocities of paper Eq. 15 [m/s]: (0, 0, -v_ad + c v_vf), c ~ U[-1, 1]."""
    v = np.zeros((n, 3))
    v[:, 2] = -v_ad + rng.uniform(-1.0, 1.0, n) * v_vf
    return v
