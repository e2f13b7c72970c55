"""Work balance of two ways to cut a stream column over D devices, measured on a run's snapshots.

    python benchmarks/decomposition_balance.py RUN_DIR [--devices 2 4 8]

For every snapshot of RUN_DIR/run.h5 (a stream run: a bed at the bottom, a sparse stream above it) and
each D, two decompositions: **z-slabs** cut at count quantiles of the heights (the faces of
``device.decomposition.SlabDecomposition.bounds``, the halo width it uses) and **x strips** of the periodic
cross-section (equal widths). Per device: owned particles, halo particles (others within the halo width of
its faces) and the pairs its force pass computes (every pair closer than cutoff + skin among its owned and
halo particles). Printed: the largest device's share against the mean (1 = balanced), the halo as a
fraction of the owned particles; a cut is impossible when a slab or strip is thinner than the halo
(its halo would come from beyond its neighbours).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from jaxdem.device.decomposition import halo_width_of, slab_faces  # noqa: E402
from jaxdem.host.case_engine import build  # noqa: E402
from jaxdem.host.io import load_run  # noqa: E402


def pairs_within(x, lx, ly, r):
    """(i, j) pairs closer than r (periodic in x and y), brute force (a few thousand particles)."""
    d = x[None, :, :] - x[:, None, :]
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    d[..., 1] -= ly * np.round(d[..., 1] / ly)
    close = np.triu(np.sum(d * d, axis=-1) < r * r, 1)
    return np.nonzero(close)


def loads(owner, halo_of, i, j, n_dev):
    """Per device: owned, halo and the pairs among its owned and halo particles."""
    owned = np.bincount(owner, minlength=n_dev)
    halo = np.array([np.sum(halo_of[k]) for k in range(n_dev)])
    work = []
    for k in range(n_dev):
        local = (owner == k) | halo_of[k]
        work.append(int(np.sum(local[i] & local[j])))
    return owned, halo, np.asarray(work)


def measure(x, lx, ly, width, r_list, min_slab, n_dev):
    i, j = pairs_within(x, lx, ly, r_list)
    z = x[:, 2]
    out = {}
    faces = slab_faces(x, np.ones(len(x), bool), n_dev, min_slab)
    owner = np.searchsorted(faces, z, side="right") - 1
    halo_of = [((z >= faces[k] - width) & (z < faces[k])) | ((z >= faces[k + 1]) & (z < faces[k + 1] + width))
               for k in range(n_dev)]
    out["z-slabs"] = loads(owner, halo_of, i, j, n_dev)
    strip = lx / n_dev
    if strip < min_slab:
        out["x strips"] = None
    else:
        owner = np.minimum((x[:, 0] // strip).astype(int), n_dev - 1)
        halo_of = []
        for k in range(n_dev):
            lo = k * strip
            dx_lo = (lo - x[:, 0]) % lx  # distance below the strip's lower face
            dx_hi = (x[:, 0] - (lo + strip)) % lx  # distance above its upper face
            halo_of.append((owner != k) & ((dx_lo < width) | (dx_hi < width)))
        out["x strips"] = loads(owner, halo_of, i, j, n_dev)
    return out, len(i)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--devices", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    args = ap.parse_args(argv)
    run = load_run(args.run_dir)
    case = run.case
    engine = build(case)
    lx, ly = case["domain"]["lx"], case["domain"]["ly"]
    rows = []
    width = halo_width_of(engine)
    for k in range(len(run.snapshot_names)):
        snap = run.snapshot(k)
        x = np.asarray(snap["position"])[snap["active"]]
        if len(x) < 20:
            continue
        for n_dev in args.devices:
            got, n_pairs = measure(x, lx, ly, width, engine.cutoff + engine.skin, width + engine.skin, n_dev)
            for scheme, res in got.items():
                row = dict(time_s=float(snap["time"]), particles=len(x), devices=n_dev, scheme=scheme)
                if res is None:
                    row["possible"] = False
                else:
                    owned, halo, work = res
                    row.update(possible=True, owned_max_over_mean=float(owned.max() / owned.mean()),
                               halo_fraction=float(halo.sum() / owned.sum()),
                               pair_work_max_over_mean=float(work.max() / work.mean()),
                               pair_work_total_over_one_device=float(work.sum() / max(n_pairs, 1)))
                rows.append(row)
                print(json.dumps(row))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
