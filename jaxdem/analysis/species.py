"""A blend's bed species by species: how many of each are in the bed, their share of its solid volume, their
packing-fraction profiles (the same slabs as the bed's: segregation shows as profiles of unlike shape), their
mean coordination and the touching pairs between each two species (mixing: a random blend touches its unlike
neighbours in proportion to their number). Arrays in, numbers out."""
from __future__ import annotations

import numpy as np

from jaxdem.analysis.coordination import touching_pairs
from jaxdem.analysis.packing_profile import packing_profile


def species_names(case):
    """The names of the case's [[species]], in id order; () without species."""
    return tuple(t["name"] for t in (case.get("species") or ()))


def species_bed(case, snap, bed, tolerance) -> dict:
    """{name: {particles, bed_particles, bed_volume_share, bed_mean_coordination, profile_phi,
    bed_contacts_with}} of a snapshot's bed (``run_analysis.snapshot_bed``) per species; {} without species.

    bed_volume_share: the species' share of the bed's solid volume (over the bed's slabs); profile_phi: its
    packing fraction per slab at the bed's ``profile_z_m``; bed_contacts_with: {other name: touching pairs
    of bed particles of the two species (bounding spheres within ``tolerance`` x (r_i + r_j))}."""
    names = species_names(case)
    if not names:
        return {}
    d = case["domain"]
    act = np.asarray(snap["active"], bool)
    sid = np.asarray(snap.get("species", np.zeros(len(act), np.int32)))[act]
    x, r, q = (np.asarray(snap[k])[act] for k in ("position", "radius", "orientation"))
    shape = np.asarray(snap["shape"])[act] if "shape" in snap else None
    in_bed, z = bed["mask"], np.asarray(bed["z"])
    slab = 4.0 * case.resolved.half_size
    top = max(bed["height"], slab)
    pairs = touching_pairs(x, bed["bounding_radius"], d["lx"], d["ly"], tolerance)
    pairs = pairs[in_bed[pairs[:, 0]] & in_bed[pairs[:, 1]]]
    between = np.zeros((len(names), len(names)), int)
    np.add.at(between, (sid[pairs[:, 0]], sid[pairs[:, 1]]), 1)
    between = between + between.T - np.diag(np.diag(between))
    profiles = []
    for s in range(len(names)):
        mine = in_bed & (sid == s)
        if mine.any() and len(z):
            profiles.append(packing_profile(x[mine], r[mine], d["lx"], d["ly"], slab, 0.0, top,
                                            shape=None if shape is None else shape[mine], orientation=q[mine])[1])
        else:
            profiles.append(np.zeros(len(z)))
    solid = sum(float(np.sum(p)) for p in profiles)
    out = {}
    for s, name in enumerate(names):
        mine = in_bed & (sid == s)
        out[name] = {"particles": int(np.sum(sid == s)), "bed_particles": int(mine.sum()),
                     "bed_volume_share": float(np.sum(profiles[s])) / solid if solid > 0 else None,
                     "bed_mean_coordination": float(np.mean(bed["coordination"][mine])) if mine.any() else None,
                     "profile_phi": profiles[s].tolist(),
                     "bed_contacts_with": {other: int(between[s, t]) for t, other in enumerate(names)}}
    return out
