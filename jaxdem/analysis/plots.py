"""Figures of a run (matplotlib, Agg), of the kinds the paper shows.

profile.png (Figs 7, 10, 12, 14, 18a, 19), coordination.png (Figs 17a, 21),
bed_height.png (Fig. 15), snapshot.png (the section y = ly / 2 coloured by coordination
number, Figs 8, 11, 13, 15, beside a 3D view of the bed's particles as their true shapes),
clusters.png (Fig. 16 in numbers), timeseries.png;
``plot_swept`` draws packing fraction against a swept parameter (Figs 17b, 18b).
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection
from matplotlib.patches import Polygon

from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.shapes.superquadric import bounding_radius


def length_unit(values_m):
    """(factor, name) to show lengths [m] in: µm below a millimetre, else mm."""
    v = np.asarray(values_m, float)
    top = float(np.nanmax(np.abs(v))) if v.size and np.isfinite(v).any() else 0.0
    return (1e6, "µm") if top < 1e-3 else (1e3, "mm")


def plot_packing_profile(analysis, ax=None, label=None):
    """Packing fraction against height from the bottom (bed particles, slabs of 2 x 2a), in um or mm."""
    ax = ax or plt.gca()
    f, unit = length_unit(analysis["profile_z_m"])
    ax.plot(analysis["profile_phi"], np.asarray(analysis["profile_z_m"]) * f, label=label)
    ax.set_xlabel("packing fraction [-]")
    ax.set_ylabel(f"height from the bottom [{unit}]")
    ax.set_xlim(0, 1)
    return ax


def plot_coordination(analysis, ax=None, which="bed", label=None):
    """Frequency of coordination numbers (touching bounding spheres) of the bed or falling particles."""
    ax = ax or plt.gca()
    h = np.asarray(analysis[f"{which}_coordination_histogram"])
    ax.plot(np.arange(len(h)), h, marker="o", label=label)
    ax.set_xlabel("coordination number [-]")
    ax.set_ylabel("frequency [-]")
    return ax


def plot_swept(values, fractions, name, ax=None, label=None):
    """Bed packing fraction against a swept case parameter (paper Figs 17b, 18b)."""
    ax = ax or plt.gca()
    ax.plot(values, fractions, marker="o", label=label)
    ax.set_xlabel(name)
    ax.set_ylabel("bed packing fraction [-]")
    return ax


def _rotation_matrices(q):
    """(N, 3, 3) body -> lab rotations of quaternions (w, x, y, z), normalised first."""
    q = np.asarray(q, float)
    return np.asarray(quaternion_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True)))


def _inside(X, shape):
    """Superquadric inside-outside function f(X) + 1 (paper Eq. 4; <= 1 inside) at body-frame points
    X (..., 3) of particles with shape rows (a, b, c, n1, n2) broadcast against X[..., 0]."""
    a, b, c, n1, n2 = (shape[..., k] for k in range(5))
    xy = np.abs(X[..., 0] / a) ** n2 + np.abs(X[..., 1] / b) ** n2
    return xy ** (n1 / n2) + np.abs(X[..., 2] / c) ** n1


def particle_sections(position, orientation, shape, y0, n_angles=72, grid=24, iterations=40):
    """True cross-sections of particles with the plane y = y0, as closed polygons in (x, z) [m].

    Each particle (centre, quaternion body -> lab, shape a, b, c, n1, n2; spheres are
    (r, r, r, 2, 2)) that the plane cuts gives one convex polygon: an interior point is
    the mean of the inside points of a grid over the bounding square (the section is
    convex, so the mean lies inside), then the boundary f = 1 is found by bisection
    along ``n_angles`` rays from it. Returns (indices of the particles cut, list of
    (n_angles, 2) arrays); sections thinner than the grid spacing are left out."""
    x = np.asarray(position, float)
    shape = np.asarray(shape, float)
    a, b, c, n1, n2 = shape.T
    r_b = np.asarray(bounding_radius(a, b, c, n1, n2))
    cut = np.nonzero(np.abs(x[:, 1] - y0) < r_b)[0]
    if not len(cut):
        return cut, []
    R = _rotation_matrices(np.asarray(orientation)[cut])
    xc, sh, rb = x[cut], shape[cut], r_b[cut]

    def f(px, pz):  # (P, ...) plane points relative to the centres -> inside function
        d = np.stack([px, np.broadcast_to((y0 - xc[:, 1]).reshape((-1,) + (1,) * (px.ndim - 1)), px.shape), pz], -1)
        body = np.einsum("pji,p...j->p...i", R, d)  # R^T d
        return _inside(body, sh.reshape((-1,) + (1,) * (px.ndim - 1) + (5,)))

    u = np.linspace(-1.0, 1.0, grid)
    gx = rb[:, None, None] * u[None, :, None] * np.ones((1, 1, grid))
    gz = rb[:, None, None] * u[None, None, :] * np.ones((1, grid, 1))
    inside = f(gx, gz) <= 1.0
    count = inside.sum(axis=(1, 2))
    keep = count > 0
    cx = np.where(keep, (gx * inside).sum(axis=(1, 2)) / np.maximum(count, 1), 0.0)
    cz = np.where(keep, (gz * inside).sum(axis=(1, 2)) / np.maximum(count, 1), 0.0)
    ang = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    dx, dz = np.cos(ang)[None, :], np.sin(ang)[None, :]
    lo = np.zeros((len(cut), n_angles))
    hi = np.broadcast_to(2.0 * rb[:, None], lo.shape).copy()
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        out = f(cx[:, None] + mid * dx, cz[:, None] + mid * dz) > 1.0
        hi = np.where(out, mid, hi)
        lo = np.where(out, lo, mid)
    s = 0.5 * (lo + hi)
    polys = [np.column_stack([xc[k, 0] + cx[k] + s[k] * dx[0], xc[k, 2] + cz[k] + s[k] * dz[0]])
             for k in range(len(cut)) if keep[k]]
    return cut[keep], polys


def _active_bodies(snap):
    """(positions [m], shape rows (a, b, c, n1, n2), quaternions) of a snapshot's active particles; a snapshot
    without shapes or orientations holds spheres: (r, r, r, 2, 2), unrotated."""
    act = np.asarray(snap["active"], bool)
    x = np.asarray(snap["position"])[act]
    n = len(x)
    shape = np.asarray(snap["shape"])[act] if "shape" in snap else \
        np.column_stack([np.repeat(np.asarray(snap["radius"])[act][:, None], 3, 1), np.full((n, 2), 2.0)])
    q = np.asarray(snap["orientation"])[act] if "orientation" in snap else np.tile([1.0, 0, 0, 0], (n, 1))
    return x, shape, q


def plot_snapshot_slice(snap, case, coordination, ax=None, z_top=None):
    """The particles' true cross-sections with the plane y = ly / 2 in the x-z plane (rounded
    squares for the paper's cubes, Figs 8, 11, 13, 15), coloured by coordination number;
    particles that straddle the periodic x boundary are drawn on both sides. z_top [m]: the top of the
    view (default: the highest section); the title names the plane and the particles it cuts."""
    ax = ax or plt.gca()
    x, shape, q = _active_bodies(snap)
    lx, ly = case["domain"]["lx"], case["domain"]["ly"]
    idx, polys = particle_sections(x, q, shape, 0.5 * ly)
    patches, colours = [], []
    for k, poly in zip(idx, polys):
        for shift in (-lx, 0.0, lx):
            p = poly + np.array([shift, 0.0])
            if p[:, 0].max() > 0 and p[:, 0].min() < lx:
                patches.append(Polygon(p * 1e6, closed=True))
                colours.append(float(np.asarray(coordination)[k]))
    pc = PatchCollection(patches, cmap="jet", edgecolor="none")
    pc.set_array(np.asarray(colours))
    pc.set_clim(0, 12)
    ax.add_collection(pc)
    ax.set_xlim(0, lx * 1e6)
    top = max(float(p[:, 1].max()) for p in polys) * 1e6 if polys else case["domain"]["lz"] * 1e6
    ax.set_ylim(0, top if z_top is None else z_top * 1e6)
    shown = sum(1 for p in polys if z_top is None or p[:, 1].min() < z_top)
    ax.set_title(f"section y = ly / 2 = {0.5 * ly * 1e6:.1f} µm: {shown} particles cut", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [µm]")
    ax.set_ylabel("z [µm]")
    plt.colorbar(pc, ax=ax, label="coordination number", shrink=0.6)
    return ax


def superquadric_surface(shape, n_eta=9, n_omega=12):
    """(n_eta, n_omega, 3) body-frame points [m] on the surface of a superquadric (a, b, c, n1, n2)
    (paper Eq. 4): x = a s(cos eta cos w) |cos eta|^(2/n1) |cos w|^(2/n2), y likewise with sin w and b,
    z = c s(sin eta) |sin eta|^(2/n1), s the sign; eta from -pi/2 to pi/2, w around the full turn."""
    a, b, c, n1, n2 = (float(v) for v in shape)
    eta = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_eta)[:, None]
    w = np.linspace(-np.pi, np.pi, n_omega)[None, :]

    def power(t, e):
        return np.sign(t) * np.abs(t) ** e

    ce, se = np.cos(eta), np.sin(eta)
    x = a * power(ce, 2.0 / n1) * power(np.cos(w), 2.0 / n2)
    y = b * power(ce, 2.0 / n1) * power(np.sin(w), 2.0 / n2)
    z = c * power(se, 2.0 / n1) * np.ones_like(w)
    return np.stack([x, y, z], -1)


def plot_bed_3d(snap, case, in_bed, ax, most=400):
    """The bed's particles (``in_bed`` over the active ones) as their true shapes in 3D, oriented by their
    quaternions and coloured by height, in the box outline (x, y the periodic lengths, z up to the bed's
    top) [µm]; at most ``most`` particles, the highest left out (the bed's lower part is what is shown)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    x, shape, q = (v[in_bed] for v in _active_bodies(snap))
    n = len(x)
    keep = np.argsort(x[:, 2])[:most]
    x, shape, q = x[keep], shape[keep], q[keep]
    lx, ly = case["domain"]["lx"], case["domain"]["ly"]
    top = float(x[:, 2].max() + np.max(shape[:, :3])) if len(x) else case["domain"]["lz"]
    faces, heights = [], []
    R = _rotation_matrices(q) if len(x) else np.zeros((0, 3, 3))
    for k in range(len(x)):
        pts = superquadric_surface(shape[k]) @ R[k].T + x[k]
        quads = np.stack([pts[:-1, :-1], pts[1:, :-1], pts[1:, 1:], pts[:-1, 1:]], 2).reshape(-1, 4, 3)
        faces.append(quads * 1e6)
        heights.append(np.full(len(quads), x[k, 2] * 1e6))
    if faces:
        pc = Poly3DCollection(np.concatenate(faces), cmap="viridis", edgecolor="none")
        pc.set_array(np.concatenate(heights))
        pc.set_clim(0.0, top * 1e6)
        ax.add_collection3d(pc)
        plt.colorbar(pc, ax=ax, label="height of the centre [µm]", shrink=0.6, pad=0.1)
    X, Y, Z = lx * 1e6, ly * 1e6, top * 1e6
    for (x0, y0), (x1, y1) in (((0, 0), (X, 0)), ((X, 0), (X, Y)), ((X, Y), (0, Y)), ((0, Y), (0, 0))):
        for z in (0.0, Z):
            ax.plot([x0, x1], [y0, y1], [z, z], color="0.4", lw=0.6)
        ax.plot([x0, x0], [y0, y0], [0.0, Z], color="0.4", lw=0.6)
    ax.set_xlim(0, X)
    ax.set_ylim(0, Y)
    ax.set_zlim(0, Z)
    ax.set_box_aspect((X, Y, Z))
    ax.set_xlabel("x [µm]")
    ax.set_ylabel("y [µm]")
    ax.set_zlabel("z [µm]")
    ax.set_title(f"the bed in 3D ({len(x)} of {n} particles, true shapes)", fontsize=8)
    return ax


def draw_run_figures(out_dir, case, a, snap, bed, ts) -> list:
    """A run's figures into ``out_dir`` (profile, coordination, bed height, snapshot section, clusters,
    time series) from its analysis ``a`` (``run_analysis.run_analysis``), its last snapshot ``snap`` and
    that snapshot's ``bed``, and its time series ``ts``; returns the paths. The host's post-run report
    (``jaxdem.host.report``) reads the run and calls this once."""
    run_dir = out_dir
    name = case["run"]["name"]
    paths = []

    def save(fig, fname):
        fig.tight_layout()
        paths.append(os.path.join(run_dir, fname))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(4, 5))
    plot_packing_profile(a, ax)
    ax.set_title(f"{name}\nbed phi = {a['bed_packing_fraction_robust']:.3f} (robust), "
                 f"{a['bed_packing_fraction']:.3f} (paper's)", fontsize=8)
    save(fig, "profile.png")

    if a.get("compaction_packing"):
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot(a["compaction_packing"], np.asarray(a["compaction_stress_pa"]), marker=".")
        ax.set_xlabel("packing fraction between floor and lid")
        ax.set_ylabel("lid stress [Pa]")
        ax.set_title(f"{name}: compaction by the lid", fontsize=8)
        save(fig, "compaction.png")

    if a.get("tap_count"):
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot(a["tap_count"], a["tapped_bed_packing_series"], marker="o")
        ax.set_xlabel("taps")
        ax.set_ylabel("bed packing fraction (robust)")
        title = f"{name}: packing against taps"
        if "hausner_ratio" in a:
            title += f" (Hausner ratio {a['hausner_ratio']:.3f})"
        ax.set_title(title, fontsize=8)
        save(fig, "tapped.png")

    fig, ax = plt.subplots(figsize=(5, 3.5))
    plot_coordination(a, ax, "bed", label=f"bed at the last snapshot\n({a['bed_particles']} particles)")
    if a["falling_count"]:
        plot_coordination(a, ax, "falling", label=f"falling, in the height window\n({a['falling_count']} particle "
                          "samples over all snapshots)")
    ax.set_title(f"{name}: coordination numbers", fontsize=8)
    ax.legend(fontsize=7)
    save(fig, "coordination.png")

    fig, ax = plt.subplots(figsize=(5, 3.5))
    t_ms = np.asarray(a["bed_height_time_s"]) * 1e3
    f, unit = length_unit(a["bed_height_series_m"])
    ax.plot(t_ms, np.asarray(a["bed_height_series_m"]) * f, marker=".", label="highest bed particle (paper)")
    ax.plot(t_ms, np.asarray(a["bed_height_robust_series_m"], float) * f, marker=".",
            label="robust (solid volume / core packing)")
    ax.legend(fontsize=8)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel(f"bed height [{unit}]")
    ax.set_title(f"{name}: bed height", fontsize=8)
    save(fig, "bed_height.png")

    fig = plt.figure(figsize=(10, 6))
    ax = fig.add_subplot(1, 2, 1)
    in_bed = np.asarray(bed["mask"], bool)
    bed_top = float(np.max(bed["position"][in_bed, 2] + bed["bounding_radius"][in_bed])) if in_bed.any() else None
    plot_snapshot_slice(snap, case, bed["coordination"], ax, z_top=None if bed_top is None else 1.2 * bed_top)
    fig.suptitle(f"{name}, t = {snap['time'] * 1e3:.3f} ms: the bed (particles linked to the floor)", fontsize=9)
    plot_bed_3d(snap, case, in_bed, fig.add_subplot(1, 2, 2, projection="3d"))
    save(fig, "snapshot.png")

    if a["falling_cluster_size"]:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.bar(a["falling_cluster_size"], a["falling_cluster_fraction"])
        ax.set_xlabel("cluster size (particles)")
        ax.set_ylabel("fraction of falling particles")
        ax.set_title(f"{name}: clusters of falling particles (in the height window, all snapshots)", fontsize=8)
        save(fig, "clusters.png")

    fig, axes = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    t = ts["time"] * 1e3
    ke = np.asarray(ts["kinetic_energy"], float)
    moving = np.isfinite(ke) & (ke > 0)  # a log axis over the energies there are (at rest: none to show)
    if moving.any():
        axes[0].semilogy(t[moving], ke[moving])
        axes[0].set_ylim(0.5 * ke[moving].min(), 2.0 * ke[moving].max())
    axes[0].set_ylabel("kinetic energy [J]")
    axes[0].set_title(f"{name}: time series", fontsize=8)
    axes[1].plot(t, 2 * ts["contacts"] / np.maximum(ts["n_active"], 1))
    axes[1].set_ylabel("contacts per particle")
    axes[2].plot(t, ts["n_active"])
    axes[2].set_ylabel("particles inserted")
    axes[2].set_xlabel("time [ms]")
    save(fig, "timeseries.png")
    return paths
