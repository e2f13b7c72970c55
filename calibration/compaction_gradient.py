"""Is the compaction observable's gradient usable? Its pathwise derivative against central differences, over seeds.

    python -m calibration.compaction_gradient --seeds 4 --out docs/mini_results/compaction_gradient/gradients.json

For each seed (a different loose cluster of 20 spheres, ``calibration.observables.cluster_compaction``,
JKR at 0.0004 J/m^2, 4 000 steps, the plate force in 8 windows of its travel): the plate force F_k, the
reverse-mode derivative dF_k/dgamma, and central differences over +-1e-4 and +-1e-2 of gamma. Where the
pathwise derivative follows the observable, all three agree; once the cluster rearranges (contacts
made and broken on step boundaries, chaotic paths) they part, and the scatter over seeds tells whether
a seed-averaged gradient could still be used. Results and the verdict: docs/results.md.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

import jaxdem  # noqa: F401  (float64)
from calibration.observables import cluster_compaction
from jaxdem.device.compiler import jit
from jaxdem.device.materials import Material
from jaxdem.host.strict_json import write_json


def measure(seeds, gamma=0.0004, count=20, steps=4000, readings=8):
    """Per seed: the compaction readings of a cohesive cluster and their pathwise derivative by the
    surface energy [per J/m^2] (``jax.jacrev`` through the run), with the run's wall time [s]."""
    m = Material(surface_energy=gamma)
    out = []
    for seed in range(seeds):
        t = time.time()
        o = cluster_compaction(m, count=count, steps=steps, readings=readings, seed=seed)
        f = jit(lambda x: o({"surface_energy": x}))
        g = jit(jax.jacrev(lambda x: o({"surface_energy": x})))
        row = {"seed": seed, "F": np.asarray(f(gamma)).tolist(), "pathwise": np.asarray(g(gamma)).tolist(),
               "travel_m": o.abscissa.tolist(), "plate_speed": o.plate_speed}
        for rel in (1e-4, 1e-2):
            h = rel * gamma
            row[f"fd_{rel:g}"] = ((np.asarray(f(gamma + h)) - np.asarray(f(gamma - h))) / (2 * h)).tolist()
        row["seconds"] = time.time() - t
        out.append(row)
        print(f"seed {seed}: {row['seconds']:.0f} s", file=sys.stderr, flush=True)
    return out


def main(argv=None):
    """The command line of this study: ``--seeds N --out FILE.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = measure(args.seeds)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
