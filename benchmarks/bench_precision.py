"""Speed of `[run] precision = "mixed"` (the contact laws and the superquadric midway solve in float32) against
"double", interleaved in one process.

Work (as bench_cubes.py): N spheres (r = 1.8228 um) or the paper's cubes (a = 1.5 um, n1 = n2 = 8, the
integer-power path), JKR + vdW at gamma = 0.004 J/m^2, random centres at a volume fraction of 0.15, random
velocities (sigma 0.3 m/s), fully periodic box, dt = 0.2 Rayleigh time, neighbour rebuilds included,
compile excluded. The two engines of a case are built once and timed in turns (double, mixed, double,
mixed, ...) so that the machine's load falls on both alike; the medians of the turns are reported.
Prints one markdown row per case:

    | case | N | double p-steps/s | mixed p-steps/s | mixed/double |

    python benchmarks/bench_precision.py [--cases spheres:4000 spheres:32000 cubes:300 cubes:4000]
                                         [--steps 100] [--turns 5] [--by-function]

``--by-function``: after each row, three profiled chunks of each engine in turns: the median kernel time per
step by function of the step (``step_kernels.kernel_time_by_function``) and the bound the contact laws' share
sets on what float32 laws can gain for the step (Amdahl: the rest of the step is the same work in both).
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
import step_kernels  # noqa: E402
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


def setup(shape, n, steps, seed=0, scoped=False):
    """{precision: (engine, params, settled state)} of one case (scoped: the step's functions under named
    scopes, for ``by_function``)."""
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
        if scoped:
            step_kernels.scope_functions(sim)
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


def by_function(engines, steps, rounds=3):
    """Kernel time per step [us] by function of the step for each precision (the median of ``rounds`` profiled
    chunks each, in turns), and what bounds mixed's gain: the contact laws' share s of a double step's kernel
    time and the laws' own ratio g (double / mixed) give at most 1 / (1 - s + s / g) for the step, the rest
    left as it is."""
    runs = {p: [] for p in PRECISIONS}
    for _ in range(rounds):  # in turns, as the rates: the machine's load falls on both alike
        for p in PRECISIONS:
            runs[p].append(step_kernels.kernel_time_by_function(*engines[p], steps))
    times = {p: {f: float(np.median([r.get(f, 0.0) for r in rs])) for f in set().union(*rs)}
             for p, rs in runs.items()}
    rows = sorted(set(times["double"]) | set(times["mixed"]), key=lambda f: -times["double"].get(f, 0.0))
    total = {p: sum(t.values()) for p, t in times.items()}
    print("| function | double [us/step] | mixed [us/step] | mixed/double time |")
    print("|---|---|---|---|")
    for f in rows:
        d, m = times["double"].get(f, 0.0), times["mixed"].get(f, 0.0)
        print(f"| {f} | {d:.0f} | {m:.0f} | {m / d if d else float('inf'):.2f} |")
    print(f"| all kernels | {total['double']:.0f} | {total['mixed']:.0f} | {total['mixed'] / total['double']:.2f} |")
    law = "compute_forces/pair_force"
    s = times["double"].get(law, 0.0) / total["double"]
    g = times["double"].get(law, 0.0) / max(times["mixed"].get(law, 0.0), 1e-9)
    print(f"contact laws: {100 * s:.0f} % of a double step's kernel time, {g:.2f}x faster in mixed: the step at most "
          f"{1 / (1 - s + s / g):.2f}x faster (with laws of no cost at all: {1 / (1 - s):.2f}x)", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["spheres:4000", "spheres:32000", "cubes:300", "cubes:4000"])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--turns", type=int, default=5)
    ap.add_argument("--by-function", action="store_true",
                    help="also profile three chunks of each precision in turns: kernel time by function of the step "
                         "and the bound the laws' share sets on mixed's gain")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind} ({platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores); {args.steps} steps a turn, {args.turns} turns, medians")
    print("| case | N | double p-steps/s | mixed p-steps/s | mixed/double |")
    print("|---|---|---|---|---|")
    for spec in args.cases:
        shape, n = spec.split(":")
        engines = setup(shape, int(n), args.steps, scoped=args.by_function)
        rate = interleaved(engines, int(n), args.steps, args.turns)
        print(f"| {shape} | {n} | {rate['double']:.3g} | {rate['mixed']:.3g} | {rate['mixed'] / rate['double']:.2f} |",
              flush=True)
        if args.by_function:
            by_function(engines, args.steps)


if __name__ == "__main__":
    main()
