"""Packing-fraction profile over horizontal slabs (paper §4.1.1) and the bed average (§4.2.2)."""
from __future__ import annotations

import numpy as np


def _sphere_volume_below(t, r):
    """Volume of a sphere of radius r below a plane at height t relative to its centre [m^3]."""
    t = np.clip(t, -r, r)
    return np.pi * (r + t) ** 2 * (2 * r - t) / 3.0


def packing_profile(position, radius, lx, ly, slab_height, z_bottom=0.0, z_top=None, active=None):
    """(slab centres [m], packing fraction per slab [-]).

    Each sphere's volume is split exactly among the slabs it spans (spherical
    caps). The slabs cover the whole periodic cross-section lx x ly.
    """
    position = np.asarray(position)
    radius = np.broadcast_to(np.asarray(radius, float), (len(position),))
    if active is not None:
        act = np.asarray(active, bool)
        position, radius = position[act], radius[act]
    if z_top is None:
        z_top = float(np.max(position[:, 2] + radius)) if len(position) else z_bottom + slab_height
    n = max(1, int(np.ceil((z_top - z_bottom) / slab_height)))
    edges = z_bottom + slab_height * np.arange(n + 1)
    z = position[:, 2]
    below = _sphere_volume_below(edges[None, :] - z[:, None], radius[:, None])  # (P, n+1)
    vol = np.sum(np.diff(below, axis=1), axis=0)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return centres, vol / (lx * ly * slab_height)


def bed_height(position, radius, active=None):
    """Height of the highest particle top [m] (the bed surface after settling)."""
    position = np.asarray(position)
    radius = np.broadcast_to(np.asarray(radius, float), (len(position),))
    if active is not None:
        act = np.asarray(active, bool)
        position, radius = position[act], radius[act]
    return float(np.max(position[:, 2] + radius)) if len(position) else 0.0


def bed_average(centres, fraction, height, exclude=0.1):
    """Mean packing fraction of the slabs inside [exclude h, (1 - exclude) h] (paper: 10 %)."""
    centres, fraction = np.asarray(centres), np.asarray(fraction)
    keep = (centres >= exclude * height) & (centres <= (1 - exclude) * height)
    return float(np.mean(fraction[keep])) if np.any(keep) else float("nan")
