"""What the paper measures on a run's beds, from its snapshots (arrays in, numbers out; no files).

For every snapshot: the bed (``bed.bed_mask``), its packing-fraction profile over slabs of 2 x (2a)
(paper §4.1.1), bed height and bed average with the top and bottom 10 % excluded (§4.2.2), the robust
bed height and packing fraction that one particle on top cannot move (``packing_profile.robust_bed``:
the core between 10 % and 90 % of the bed's solid volume), and the coordination numbers. Over all
snapshots (``run_analysis``): the bed height against time (Fig. 15), the coordination histogram of the
final bed (Figs 17a, 21), and the coordination numbers and cluster sizes of falling particles (not in
the bed) whose centre is in the falling window (Fig. 17a: 1 to 2 mm; Fig. 16). Reading the run and
writing analysis.json is the host's (``jaxdem.host.report``).

``case`` is a validated case (``jaxdem.host.config.load_case``): its sections and ``case.resolved``.
"""
from __future__ import annotations

import numpy as np

from jaxdem.analysis.bed import bed_mask
from jaxdem.analysis.clusters import cluster_size_distribution, cluster_sizes, connected_components
from jaxdem.analysis.coordination import coordination_histogram, touching_pairs
from jaxdem.analysis.packing_profile import bed_average, bed_height, packing_profile, profile_slope, robust_bed
from jaxdem.analysis.species import species_bed

COORDINATION_TOLERANCE = 1e-3  # bounding spheres "in contact" (paper §4.1.1): gap <= 0.1 % of r_i + r_j


def falling_window(case, bed_top):
    """(z_low, z_high) [m] of the falling-particle window: given, or the middle third between the
    bed top and the bottom of the insertion region."""
    an = case["analysis"]
    source = case.resolved.factory[0] if case["insertion"]["kind"] == "stream" else case.resolved.insertion_top
    lo = bed_top + (source - bed_top) / 3.0 if an["falling_z_min"] == "auto" else an["falling_z_min"]
    hi = bed_top + 2.0 * (source - bed_top) / 3.0 if an["falling_z_max"] == "auto" else an["falling_z_max"]
    return lo, hi


def snapshot_bed(snap, case):
    """Bed of one snapshot: mask, height, profile (z, phi), average, and the coordination numbers,
    positions and bounding radii of all active particles."""
    d, an = case["domain"], case["analysis"]
    act = np.asarray(snap["active"], bool)
    x = np.asarray(snap["position"])[act]
    rb = np.asarray(snap.get("bounding_radius", snap["radius"]))[act]
    pairs = touching_pairs(x, rb, d["lx"], d["ly"], an["bed_contact_tolerance"])
    in_bed = bed_mask(x, rb, d["lx"], d["ly"], 0.0, an["bed_contact_tolerance"], pairs=pairs)
    r = np.asarray(snap["radius"])[act]
    shape = np.asarray(snap["shape"])[act] if "shape" in snap else None
    q = np.asarray(snap["orientation"])[act]
    h = bed_height(x[in_bed], rb[in_bed])  # bounding-sphere tops: a conservative bed surface
    slab = 4.0 * case.resolved.half_size  # 2 x 2a (paper §4.1.1)
    if np.any(in_bed):
        z, phi = packing_profile(x[in_bed], r[in_bed], d["lx"], d["ly"], slab, 0.0, max(h, slab),
                                 shape=None if shape is None else shape[in_bed], orientation=q[in_bed])
    else:
        z, phi = np.zeros(0), np.zeros(0)
    coord = np.bincount(touching_pairs(x, rb, d["lx"], d["ly"], COORDINATION_TOLERANCE).ravel(), minlength=len(x))
    h_r, phi_r = robust_bed(x[in_bed], r[in_bed], d["lx"], d["ly"], None if shape is None else shape[in_bed],
                            q[in_bed]) if np.any(in_bed) else (float("nan"), float("nan"))
    return {"mask": in_bed, "height": h, "z": z, "phi": phi, "average": bed_average(z, phi, h) if len(z) else
            float("nan"), "robust_height": h_r, "robust_average": phi_r, "coordination": coord, "position": x,
            "bounding_radius": rb}


def bed_summary(bed) -> dict:
    """A settled bed (``snapshot_bed``) as summary.json reports it: bed_particles, the paper's bed height
    and average (bed_height_m, bed_packing_fraction), the robust ones (docs/physics.md) and the bed's
    mean coordination."""
    return {"bed_particles": int(bed["mask"].sum()), "bed_height_m": bed["height"],
            "bed_packing_fraction": bed["average"], "bed_height_robust_m": bed["robust_height"],
            "bed_packing_fraction_robust": bed["robust_average"],
            "bed_profile_slope_per_mm": 1e-3 * profile_slope(bed["z"], bed["phi"], bed["robust_height"]),
            "bed_mean_coordination": float(np.mean(bed["coordination"][bed["mask"]])) if bed["mask"].any()
            else float("nan")}


def falling_statistics(case, bed, window):
    """(coordination numbers of the falling particles with centres in the window, sizes of all
    falling clusters, sizes of the clusters with a member in the window)."""
    d = case["domain"]
    x, rb = bed["position"], bed["bounding_radius"]
    falling = ~bed["mask"]
    inside = falling & (x[:, 2] >= window[0]) & (x[:, 2] <= window[1])
    idx = np.nonzero(falling)[0]
    pairs = touching_pairs(x[idx], rb[idx], d["lx"], d["ly"], COORDINATION_TOLERANCE)
    labels = connected_components(len(idx), pairs)
    in_window = inside[idx]
    sizes = cluster_sizes(labels)
    size_of = dict(zip(*np.unique(labels, return_counts=True)))
    window_sizes = np.array([size_of[lab] for lab in np.unique(labels[in_window])], int)
    return bed["coordination"][inside], sizes, window_sizes


def run_analysis(case, snapshots):
    """(the analysis of a run, its last snapshot, that snapshot's bed) from ``snapshots``, an iterable of
    snapshot dicts in time order (``RunData.snapshot``), each read and its bed computed once. The
    analysis is what analysis.json holds: the final bed (``bed_summary``), its profile and coordination
    histogram, the falling particles' coordination and clusters in their window over all snapshots,
    and the bed height and packing fraction against time."""
    times, heights, averages, robust_heights, robust_averages = [], [], [], [], []
    fall_z, fall_sizes = [], []
    snap = bed = None
    for snap in snapshots:
        bed = snapshot_bed(snap, case)
        times.append(snap["time"]); heights.append(bed["height"]); averages.append(bed["average"])
        robust_heights.append(bed["robust_height"]); robust_averages.append(bed["robust_average"])
        z, _, ws = falling_statistics(case, bed, falling_window(case, bed["height"]))
        fall_z.append(z); fall_sizes.append(ws)
    if snap is None:
        raise ValueError("run_analysis: the run holds no snapshot (run.snapshots = 0?)")
    fall_z = np.concatenate(fall_z)
    fall_sizes = np.concatenate(fall_sizes)
    s, frac = cluster_size_distribution(fall_sizes) if len(fall_sizes) else (np.zeros(0), np.zeros(0))
    out = {
        "time_s": float(snap["time"]), "particles_active": int(np.sum(snap["active"])),
        "falling_particles": int((~bed["mask"]).sum()), **bed_summary(bed),
        "profile_z_m": bed["z"].tolist(), "profile_phi": bed["phi"].tolist(),
        "bed_coordination_histogram": coordination_histogram(bed["coordination"][bed["mask"]]).tolist(),
        "falling_window_m": list(falling_window(case, bed["height"])),
        "falling_count": int(len(fall_z)),
        "falling_mean_coordination": float(np.mean(fall_z)) if len(fall_z) else float("nan"),
        "falling_coordination_histogram": coordination_histogram(fall_z).tolist(),
        "falling_cluster_size": s.tolist(), "falling_cluster_fraction": frac.tolist(),
        "bed_height_time_s": times, "bed_height_series_m": heights, "bed_packing_series": averages,
        "bed_height_robust_series_m": robust_heights, "bed_packing_robust_series": robust_averages,
        **tapped_packing(case, times, robust_averages),
    }
    by_species = species_bed(case, snap, bed, COORDINATION_TOLERANCE)
    if by_species:
        out["species"] = by_species
    return out, snap, bed


def tapped_packing(case, times, packing) -> dict:
    """A tapped run's bed against its tap count (the case's ``[tapping]``): the bed packing fraction (robust)
    measured just before each tap and once the last tap's rest is over, the poured (0 taps) and tapped
    (all taps) packing and their ratio, the Hausner ratio (tapped / poured bulk density; a powder above
    ~1.25 counts as cohesive). {} for a run without taps."""
    marks = case.resolved.tap_times  # the taps' times, then the last rest's end
    if not marks:
        return {}
    half = 0.5 * case.resolved.dt
    count, phi = [], []
    for n, tm in enumerate(marks):
        at = [p for t, p in zip(times, packing) if abs(t - tm) < half]
        if at:
            count.append(n)
            phi.append(float(at[-1]))
    out = {"tap_count": count, "tapped_bed_packing_series": phi}
    if count and count[0] == 0 and count[-1] == len(marks) - 1:
        out.update(poured_bed_packing=phi[0], tapped_bed_packing=phi[-1],
                   hausner_ratio=phi[-1] / phi[0] if phi[0] > 0 else float("nan"))
    return out
