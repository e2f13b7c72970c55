"""Figures of a run (matplotlib, Agg): packing-fraction profile and time series."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxdem.analysis import bed_height, packing_profile  # noqa: E402
from jaxdem.io import load_run  # noqa: E402


def plot_packing_profile(run, ax=None, label=None):
    """Packing fraction against height from the bottom, paper Figs 7, 10, 12, 14, 18, 19 [mm]."""
    case = run.case
    snap = run.snapshot(-1)
    r = float(np.max(snap["radius"]))
    h = bed_height(snap["position"], snap["radius"], snap["active"])
    z, phi = packing_profile(snap["position"], snap["radius"], case["domain"]["lx"], case["domain"]["ly"], 4 * r,
                             0.0, h, snap["active"])
    ax = ax or plt.gca()
    ax.plot(phi, z * 1e3, label=label)
    ax.set_xlabel("packing fraction [-]")
    ax.set_ylabel("height from the bottom [mm]")
    ax.set_xlim(0, 1)
    return ax


def run_figures(run_dir) -> list:
    """Write profile.png and timeseries.png into the run directory; return their paths."""
    run = load_run(run_dir)
    paths = []
    fig, ax = plt.subplots(figsize=(4, 5))
    plot_packing_profile(run, ax)
    ax.set_title(run.case["run"]["name"])
    fig.tight_layout()
    paths.append(os.path.join(run_dir, "profile.png"))
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    ts = run.timeseries
    fig, axes = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    t = ts["time"] * 1e3
    axes[0].semilogy(t, np.maximum(ts["kinetic_energy"], 1e-300))
    axes[0].set_ylabel("kinetic energy [J]")
    axes[1].plot(t, 2 * ts["contacts"] / np.maximum(ts["n_active"], 1))
    axes[1].set_ylabel("contacts per particle")
    axes[2].plot(t, ts["max_overlap_ratio"])
    axes[2].set_ylabel("max overlap / r")
    axes[2].set_xlabel("time [ms]")
    fig.tight_layout()
    paths.append(os.path.join(run_dir, "timeseries.png"))
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths
