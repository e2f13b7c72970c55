"""Packing-fraction profile over horizontal slabs (paper §4.1.1) and the bed average (§4.2.2).

Each particle's volume is split among the slabs it spans: exactly for spheres
(spherical caps), by a quadrature for superquadrics (a body-frame grid of
points inside the surface, weighted so that they sum to the closed-form
volume, rotated with the particle).
"""
from __future__ import annotations

import numpy as np

from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.shapes.superquadric import superquadric_volume

QUADRATURE_POINTS = 10  # per body axis for superquadrics (10^3 cells, those inside the surface kept)


def _sphere_volume_below(t, r):
    """Volume of a sphere of radius r below a plane at height t relative to its centre [m^3]."""
    t = np.clip(t, -r, r)
    return np.pi * (r + t) ** 2 * (2 * r - t) / 3.0


def superquadric_quadrature(shape, points=QUADRATURE_POINTS):
    """(body-frame cell centres (M, 3) [m], weights (M,) [m^3], cell edges (3,) [m]) for one
    superquadric (a, b, c, n1, n2).

    Cells of a points^3 grid over the bounding box, kept where the shape function at the
    centre is <= 0; the weights are equal and sum to the closed-form volume.
    """
    a, b, c, n1, n2 = (float(v) for v in shape)
    u = (np.arange(points) + 0.5) / points * 2.0 - 1.0
    X, Y, Z = np.meshgrid(a * u, b * u, c * u, indexing="ij")
    f = (np.abs(X / a) ** n2 + np.abs(Y / b) ** n2) ** (n1 / n2) + np.abs(Z / c) ** n1
    inside = f <= 1.0
    pts = np.column_stack([X[inside], Y[inside], Z[inside]])
    vol = float(superquadric_volume(a, b, c, n1, n2))
    return pts, np.full(len(pts), vol / len(pts)), 2.0 * np.array([a, b, c]) / points


def _split_cells(z_centre, height, weight, z0, slab, n_slabs):
    """Volume per slab of cells spread uniformly over [z - height/2, z + height/2] (height < slab)."""
    lo, hi = z_centre - 0.5 * height, z_centre + 0.5 * height
    k_lo = np.floor((lo - z0) / slab).astype(np.int64)
    k_hi = np.floor((hi - z0) / slab).astype(np.int64)
    edge = z0 + k_hi * slab
    below = np.where(k_hi > k_lo, np.clip((edge - lo) / height, 0.0, 1.0), 1.0)
    out = np.zeros(n_slabs + 2)
    for k, w in ((k_lo, weight * below), (k_hi, weight * (1.0 - below))):
        out += np.bincount(np.clip(k + 1, 0, n_slabs + 1), weights=w, minlength=n_slabs + 2)
    return out[1:-1]  # drop what lies below the first or above the last edge


def _slab_edges(z_bottom, z_top, slab_height):
    n = max(1, int(np.ceil((z_top - z_bottom) / slab_height - 1e-9)))
    return z_bottom + slab_height * np.arange(n + 1)


def volume_per_slab(position, radius, edges, shape=None, orientation=None):
    """Solid volume of the particles in each slab between consecutive ``edges`` [m^3].

    shape (N, 5) and orientation (N, 4) given: rows with n1 = n2 = 2 and a = b = c are
    spheres (exact caps); the others use ``superquadric_quadrature``, each cell's volume
    spread evenly over its vertical extent so that the split varies smoothly with height.
    """
    position = np.asarray(position, float)
    radius = np.broadcast_to(np.asarray(radius, float), (len(position),))
    vol = np.zeros(len(edges) - 1)
    sphere = np.ones(len(position), bool)
    if shape is not None:
        shape = np.asarray(shape, float)
        sphere = np.all(shape[:, 3:] == 2.0, axis=1) & np.all(shape[:, :3] == shape[:, :1], axis=1)
    if np.any(sphere):
        z, r = position[sphere, 2], radius[sphere]
        below = _sphere_volume_below(edges[None, :] - z[:, None], r[:, None])
        vol += np.sum(np.diff(below, axis=1), axis=0)
    if np.any(~sphere):
        idx = np.nonzero(~sphere)[0]
        kinds, inverse = np.unique(shape[idx], axis=0, return_inverse=True)
        slab = float(edges[1] - edges[0])
        for k, kind in enumerate(kinds):
            rows = idx[inverse.ravel() == k]
            pts, w, cell = superquadric_quadrature(kind)
            if np.max(cell) * np.sqrt(3.0) >= slab:
                raise ValueError(f"slab height {slab:.3g} m is not allowed: must exceed the quadrature cell "
                                 f"diagonal {np.max(cell) * np.sqrt(3.0):.3g} m")
            for start in range(0, len(rows), 4096):
                sel = rows[start:start + 4096]
                R = np.asarray(quaternion_to_matrix(np.asarray(orientation, float)[sel]))
                z = position[sel, 2][:, None] + np.einsum("mk,nk->nm", pts, R[:, 2, :])  # lab z of the cells
                height = np.abs(R[:, 2, :]) @ cell  # lab-z extent of a rotated cell
                vol += _split_cells(z.ravel(), np.repeat(height, len(pts)), np.tile(w, len(sel)), edges[0], slab,
                                    len(edges) - 1)
    return vol


def packing_profile(position, radius, lx, ly, slab_height, z_bottom=0.0, z_top=None, active=None, shape=None,
                    orientation=None):
    """(slab centres [m], packing fraction per slab [-]) over the whole cross-section lx x ly.

    Slabs of ``slab_height`` (paper: 2 x 2a) from z_bottom up to z_top (default: the
    highest particle top). shape/orientation: see ``volume_per_slab``.
    """
    position = np.asarray(position, float)
    radius = np.broadcast_to(np.asarray(radius, float), (len(position),))
    if active is not None:
        act = np.asarray(active, bool)
        position, radius = position[act], radius[act]
        shape = None if shape is None else np.asarray(shape)[act]
        orientation = None if orientation is None else np.asarray(orientation)[act]
    if z_top is None:
        reach = radius if shape is None else np.max(np.asarray(shape)[:, :3], axis=1) * np.sqrt(3.0)
        z_top = float(np.max(position[:, 2] + np.maximum(reach, radius))) if len(position) else z_bottom + slab_height
    edges = _slab_edges(z_bottom, z_top, slab_height)
    vol = volume_per_slab(position, radius, edges, shape, orientation)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return centres, vol / (lx * ly * slab_height)


def bed_height(position, radius, active=None):
    """Height of the highest particle top [m] among the given (e.g. bed) particles."""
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


ROBUST_QUANTILES = (0.1, 0.9)  # the core of a bed: between the heights holding 10 % and 90 % of its solid


def volume_quantile_heights(position, radius, quantiles, shape=None, orientation=None, z_bottom=0.0):
    """(heights z_q [m] below which the fraction q of the particles' solid volume lies, that volume [m^3]).

    The solid volume is split into thin slabs (a tenth of the particle size, or just
    over the superquadric quadrature cell) and its cumulative sum interpolated."""
    position = np.asarray(position, float)
    radius = np.broadcast_to(np.asarray(radius, float), (len(position),))
    size = 2.0 * float(np.max(radius))
    res = 0.1 * size
    if shape is not None:
        shape = np.asarray(shape, float)
        sphere = np.all(shape[:, 3:] == 2.0, axis=1)
        size = 2.0 * float(np.max(np.where(sphere, radius, np.max(shape[:, :3], axis=1) * np.sqrt(3.0))))
        cell = np.where(sphere, 0.0, np.max(shape[:, :3], axis=1) * 2.0 / QUADRATURE_POINTS * np.sqrt(3.0))
        res = max(0.05 * size, 1.05 * float(np.max(cell)))
    edges = _slab_edges(z_bottom, float(np.max(position[:, 2])) + size, res)
    cum = np.concatenate([[0.0], np.cumsum(volume_per_slab(position, radius, edges, shape, orientation))])
    return np.interp(np.asarray(quantiles, float) * cum[-1], cum, edges), float(cum[-1])


def robust_bed(position, radius, lx, ly, shape=None, orientation=None, z_bottom=0.0, quantiles=ROBUST_QUANTILES):
    """(bed height H_r [m], bed packing fraction phi_r [-]) that one particle cannot move much.

    phi_r is the mean solid fraction of the bed's core, between the heights z_lo and
    z_hi that hold 10 % and 90 % of the bed's solid volume V; H_r = V / (lx ly phi_r) =
    (z_hi - z_lo) / 0.8 is the height of a uniform bed of that packing holding all of
    V. A particle of volume v added on top moves H_r by about v / V relative and phi_r
    by less; the paper's measure (the highest particle's top, slabs in 10-90 % of it)
    moves by up to a particle diameter. A uniform bed from z_bottom to z_bottom + H
    gives H_r = H and its packing fraction. (nan, nan) for an empty bed."""
    if len(position) == 0:
        return float("nan"), float("nan")
    (lo, hi), total = volume_quantile_heights(position, radius, quantiles, shape, orientation, z_bottom)
    share = quantiles[1] - quantiles[0]
    if not hi > lo:
        return float("nan"), float("nan")
    return float((hi - lo) / share), float(share * total / (lx * ly * (hi - lo)))


def profile_slope(centres, fraction, height, z_bottom=0.0):
    """Least-squares slope d phi / dz [1/m] of the packing profile inside the bed: the slabs (centres
    ``centres``, uniform width) lying wholly below ``height`` (the robust bed height), the partly filled
    top left out. Negative: the bed is densest at the bottom (the at-once profile of the paper's §4.2.1);
    about 0: a flat profile (its stream bed). nan with fewer than two such slabs."""
    centres, fraction = np.asarray(centres, float), np.asarray(fraction, float)
    if len(centres) < 2 or not np.isfinite(height):
        return float("nan")
    width = float(centres[1] - centres[0])
    keep = centres + 0.5 * width <= z_bottom + height
    if np.sum(keep) < 2:
        return float("nan")
    return float(np.polyfit(centres[keep], fraction[keep], 1)[0])
