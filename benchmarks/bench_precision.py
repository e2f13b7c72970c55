"""Speed of `[run] precision = "mixed"` (the contact laws in float32) against "double", interleaved in one process.

Work (as bench_cubes.py): N spheres (r = 1.8228 um) or the paper's cubes (a = 1.5 um, n1 = n2 = 8, the
integer-power path), JKR + vdW at gamma = 0.004 J/m^2, random centres at a volume fraction of 0.15, random
velocities (sigma 0.3 m/s), fully periodic box, dt = 0.2 Rayleigh time, neighbour rebuilds included,
compile excluded. The two engines of a case are built once and timed in turns (double, mixed, double,
mixed, ...) so that the machine's load falls on both alike; the medians of the turns are reported.
Prints one markdown row per case:

    | case | N | double p-steps/s | mixed p-steps/s | mixed/double |

    python benchmarks/bench_precision.py [--cases spheres:4000 spheres:32000 cubes:300 cubes:4000]
                                         [--steps 100] [--turns 5]
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_cubes import CUBE, DT, MAT, PHI, R_B, R_EQ  # noqa: E402
from jaxdem.device.contact.force_model import ForceModel  # noqa: E402
from jaxdem.device.domain import Domain  # noqa: E402
from jaxdem.device.engine import make_engine  # noqa: E402
from jaxdem.device.forces import make_params  # noqa: E402
from jaxdem.device.shapes import pair_geometry  # noqa: E402
from jaxdem.device.shapes.sphere import make_spheres  # noqa: E402
from jaxdem.device.shapes.superquadric import make_superquadrics  # noqa: E402
from jaxdem.device.state import random_orientations  # noqa: E402
from jaxdem.host.insertion import random_positions  # noqa: E402

PRECISIONS = ("double", "mixed")


def setup(shape, n, steps, seed=0):
    """{precision: (engine, params, settled state)} of one case."""
    cubes = shape == "cubes"
    L = (n * 4 / 3 * np.pi * R_EQ**3 / PHI) ** (1 / 3)
    dom = Domain(lx=L, ly=L, z_bottom=0.0, z_top=L, periodic_z=True)
    rng = np.random.default_rng(seed)
    pos = random_positions(dom, n, R_B if cubes else R_EQ, 0.0, L, rng)
    vel = rng.normal(0.0, 0.3, (n, 3))
    vel -= vel.mean(axis=0)
    q = random_orientations(n, rng)
    out = {}
    for precision in PRECISIONS:
        ps = (make_superquadrics(pos, CUBE, MAT.density, velocity=vel, orientation=q) if cubes
              else make_spheres(pos, R_EQ, MAT.density, velocity=vel))
        sim = make_engine(dom, ForceModel("jkr+vdw", precision=precision), R_B if cubes else R_EQ, MAT.d_max,
                          skin=0.4 * R_EQ, geometry=pair_geometry("superquadric", shape_exponent=8, isotropic=True) if cubes else None)
        params = make_params(MAT, DT, gravity=(0, 0, 0))
        s = sim.initial_state(ps, params)
        for _ in range(2):  # compile, and let the buffers settle (a regrown buffer recompiles)
            s = jax.block_until_ready(sim.advance(s, params, steps))
        out[precision] = (sim, params, s)
    return out


def interleaved(engines, n, steps, turns):
    """{precision: median particle-steps/s} over ``turns`` turns of double then mixed."""
    times = {p: [] for p in PRECISIONS}
    for _ in range(turns):
        for p in PRECISIONS:
            sim, params, s = engines[p]
            t = time.perf_counter()
            s = jax.block_until_ready(sim.advance(s, params, steps))
            times[p].append(time.perf_counter() - t)
            engines[p] = (sim, params, s)
    return {p: n * steps / float(np.median(t)) for p, t in times.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["spheres:4000", "spheres:32000", "cubes:300", "cubes:4000"])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--turns", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind} ({platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores); {args.steps} steps a turn, {args.turns} turns, medians")
    print("| case | N | double p-steps/s | mixed p-steps/s | mixed/double |")
    print("|---|---|---|---|---|")
    for spec in args.cases:
        shape, n = spec.split(":")
        rate = interleaved(setup(shape, int(n), args.steps), int(n), args.steps, args.turns)
        print(f"| {shape} | {n} | {rate['double']:.3g} | {rate['mixed']:.3g} | {rate['mixed'] / rate['double']:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
