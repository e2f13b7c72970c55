"""The paper's columns over D devices, on paper: particles per device, halo, bytes exchanged, wall time.

    python benchmarks/paper_scaling.py [--rate 2e5] [--latency-us 20] [--bandwidth-gbs 100] [--phi 0.3]

Columns (the paper's cubes, 3 um edge): N = 60 (§4.2.4: 3.6e5 cubes, 4.29e6 steps, `jaxdem info
cases/paper/4_2_4_force_model_equivalence.toml`) and N = 100 (§4.2.3's widest: ~1e6 cubes over ~1.7e6 steps,
the paper-scale target). Assumptions, each a flag:
- slab faces lie in the bed at packing fraction ``--phi``: a face's halo is (N a)^2 x halo width x phi / a^3
  (the halo width cutoff + 3 skin of the paper cube, ``decomposition.halo_width_of``);
- a device's step costs (owned + halo) / rate, ``--rate`` the one-device rate in particle-steps per second
  (default: this CPU's measured cube rate; 4e8 is the GPU goal for one H100);
- each step exchanges the halo kinematics (14 doubles per particle and face, both ways) and does three small
  reductions (rebuild decision, health flags, the culprit only on failure: counted as two), each costing
  ``--latency-us`` plus bytes over ``--bandwidth-gbs``;
- rebuild-time migration and the per-chunk decompose/compose are left out (once per build / chunk).
"""
from __future__ import annotations

import argparse
import json

A = 3.0e-6  # cube edge [m]
HALO_WIDTH = 7.716763132810242e-06  # cutoff + 3 skin of the paper cube [m] (benchmarks/decomposition_memory.py)
COLUMNS = {"N = 60": dict(width=60, particles=3.6e5, steps=4.29e6),
           "N = 100": dict(width=100, particles=1.0e6, steps=1.7e6)}
KIN_BYTES = 14 * 8


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=2.0e5, help="one-device particle-steps per second")
    ap.add_argument("--latency-us", type=float, default=20.0)
    ap.add_argument("--bandwidth-gbs", type=float, default=100.0)
    ap.add_argument("--phi", type=float, default=0.3)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 4, 8])
    args = ap.parse_args(argv)
    rows = []
    for name, c in COLUMNS.items():
        halo_face = (c["width"] * A) ** 2 * HALO_WIDTH * args.phi / A ** 3
        for d in args.devices:
            owned = c["particles"] / d
            faces = 0 if d == 1 else 2  # an interior slab (the outer ones have one face)
            halo = faces * halo_face
            compute = (owned + halo) / args.rate
            sent = faces * halo_face * KIN_BYTES
            comm = 0.0 if d == 1 else (2 + 2) * args.latency_us * 1e-6 + 2 * sent / (args.bandwidth_gbs * 1e9)
            step = compute + comm
            rows.append(dict(column=name, devices=d, particles_per_device=round(owned), halo_per_device=round(halo),
                             halo_fraction=halo / owned, bytes_sent_per_step=round(sent), ms_per_step=1e3 * step,
                             communication_share=comm / step, wall_hours=step * c["steps"] / 3600.0))
    print(f"{'column':8} {'D':>2} {'per device':>10} {'halo':>6} {'halo %':>6} {'kB sent/step':>12} "
          f"{'ms/step':>9} {'comm %':>6} {'wall h':>9}")
    for r in rows:
        print(f"{r['column']:8} {r['devices']:>2} {r['particles_per_device']:>10} {r['halo_per_device']:>6} "
              f"{100 * r['halo_fraction']:>6.1f} {r['bytes_sent_per_step'] / 1e3:>12.0f} {r['ms_per_step']:>9.3f} "
              f"{100 * r['communication_share']:>6.1f} {r['wall_hours']:>9.3g}")
    print(json.dumps(dict(assumptions=vars(args), rows=rows)))


if __name__ == "__main__":
    main()
