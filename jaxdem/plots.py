"""Figures of a run (matplotlib, Agg), of the kinds the paper shows.

profile.png (Figs 7, 10, 12, 14, 18a, 19), coordination.png (Figs 17a, 21),
bed_height.png (Fig. 15), snapshot.png (a slice coloured by coordination
number, Figs 8, 11, 13, 15), clusters.png (Fig. 16 in numbers), timeseries.png;
``plot_swept`` draws packing fraction against a swept parameter (Figs 17b, 18b).
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_packing_profile(analysis, ax=None, label=None):
    """Packing fraction against height from the bottom [mm] (bed particles, slabs of 2 x 2a)."""
    ax = ax or plt.gca()
    ax.plot(analysis["profile_phi"], np.asarray(analysis["profile_z_m"]) * 1e3, label=label)
    ax.set_xlabel("packing fraction [-]")
    ax.set_ylabel("height from the bottom [mm]")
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


def plot_snapshot_slice(snap, case, coordination, ax=None, thickness=None):
    """Particles with centres in a y slab through the middle, drawn as circles of their
    volume-equivalent radius in the x-z plane, coloured by coordination number."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle
    ax = ax or plt.gca()
    act = np.asarray(snap["active"], bool)
    x, r = np.asarray(snap["position"])[act], np.asarray(snap["radius"])[act]
    ly = case["domain"]["ly"]
    thickness = thickness or 4 * float(np.max(r)) if len(r) else 1.0
    sel = np.abs(x[:, 1] - 0.5 * ly) <= 0.5 * thickness
    patches = [Circle((xi[0] * 1e6, xi[2] * 1e6), ri * 1e6) for xi, ri in zip(x[sel], r[sel])]
    pc = PatchCollection(patches, cmap="jet", edgecolor="none")
    pc.set_array(np.asarray(coordination)[sel].astype(float))
    pc.set_clim(0, 12)
    ax.add_collection(pc)
    ax.set_xlim(0, case["domain"]["lx"] * 1e6)
    top = float(np.max(x[:, 2] + r)) * 1e6 if len(x) else case["domain"]["lz"] * 1e6
    ax.set_ylim(0, top)
    ax.set_aspect("equal")
    ax.set_xlabel("x [um]")
    ax.set_ylabel("z [um]")
    plt.colorbar(pc, ax=ax, label="coordination number")
    return ax


def run_figures(run_dir) -> list:
    """Analyse the run (analysis.json), write its figures and run.xdmf; return the figure paths."""
    from jaxdem.analysis.run_report import analyze_run, snapshot_bed
    from jaxdem.io import load_run, write_xdmf
    run = load_run(run_dir)
    case = run.case
    a = analyze_run(run_dir)
    write_xdmf(run_dir)
    name = case["run"]["name"]
    paths = []

    def save(fig, fname):
        fig.tight_layout()
        paths.append(os.path.join(run_dir, fname))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(4, 5))
    plot_packing_profile(a, ax)
    ax.set_title(f"{name}: bed phi = {a['bed_packing_fraction']:.3f}", fontsize=9)
    save(fig, "profile.png")

    fig, ax = plt.subplots(figsize=(5, 3.5))
    plot_coordination(a, ax, "bed", label=f"bed ({a['bed_particles']})")
    if a["falling_count"]:
        plot_coordination(a, ax, "falling", label=f"falling, in window ({a['falling_count']})")
    ax.legend()
    save(fig, "coordination.png")

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(np.asarray(a["bed_height_time_s"]) * 1e3, np.asarray(a["bed_height_series_m"]) * 1e3, marker=".")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("bed height [mm]")
    save(fig, "bed_height.png")

    snap = run.snapshot(-1)
    bed = snapshot_bed(snap, case)
    fig, ax = plt.subplots(figsize=(5, 6))
    plot_snapshot_slice(snap, case, bed["coordination"], ax)
    ax.set_title(f"t = {snap['time'] * 1e3:.3f} ms", fontsize=9)
    save(fig, "snapshot.png")

    if a["falling_cluster_size"]:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.bar(a["falling_cluster_size"], a["falling_cluster_fraction"])
        ax.set_xlabel("cluster size (particles)")
        ax.set_ylabel("fraction of falling particles")
        save(fig, "clusters.png")

    ts = run.timeseries
    fig, axes = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    t = ts["time"] * 1e3
    axes[0].semilogy(t, np.maximum(ts["kinetic_energy"], 1e-300))
    axes[0].set_ylabel("kinetic energy [J]")
    axes[1].plot(t, 2 * ts["contacts"] / np.maximum(ts["n_active"], 1))
    axes[1].set_ylabel("contacts per particle")
    axes[2].plot(t, ts["n_active"])
    axes[2].set_ylabel("particles inserted")
    axes[2].set_xlabel("time [ms]")
    save(fig, "timeseries.png")
    return paths
