"""Cost of the paper's cubes against spheres of the same volume-equivalent radius.

Work: N superquadric cubes (a = b = c = 1.5 um, n1 = n2 = 8) or N spheres (r = 1.8228 um,
the cubes' volume-equivalent radius), JKR + vdW, gamma = 0.004 J/m^2, the same centres
(random, bounding spheres not overlapping, volume fraction 0.15), random orientations,
random velocities sigma 0.3 m/s, fully periodic box, dt = 0.2 Rayleigh time, neighbour
rebuilds included, compile excluded; the cubes turn as isotropic bodies (a = b = c, n1 = n2: the
geometry a case of them builds). Every engine is built and warmed up first, then the
variants are timed in turns (spheres, cubes, cubes with stragglers "solve", cubes any-n; one
chunk each, `--repeats` rounds, every chunk from the variant's same warmed-up start; the spheres' chunk 3
times a round, its mean taken, so that each variant's turn takes about as long), so that the machine's load
changes hit all of them alike; the cost ratio is the median over the rounds of each round's cube/sphere
ratio of the time a step (a chunk that regrew
a buffer, and so recompiled, is left out of the medians). Reports
particle-steps/s (medians), the cube/sphere cost ratio (cubes on the n1 = n2 = 8 integer-power
path that runs use, and on the any-n path) and the mean midway-point Newton iterations per pair
per step.

    python benchmarks/bench_cubes.py [--sizes 4000 32000] [--steps 100] [--repeats 3] [--settle STEPS]
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import jaxdem  # noqa: E402,F401
from jaxdem.device.contact.force_model import ForceModel  # noqa: E402
from jaxdem.device.domain import Domain  # noqa: E402
from jaxdem.device.forces import make_params  # noqa: E402
from jaxdem.host.insertion import random_positions  # noqa: E402
from jaxdem.device.materials import Material, rayleigh_time  # noqa: E402
from jaxdem.device.shapes.superquadric import bounding_radius, volume_equivalent_radius  # noqa: E402
from jaxdem.device.shapes import pair_geometry  # noqa: E402
from jaxdem.device.shapes import superquadric  # noqa: E402
from jaxdem.device.shapes.superquadric import DEFAULT_STRAGGLERS  # noqa: E402
from jaxdem.device.engine import advance, make_engine  # noqa: E402
from jaxdem.device.shapes.sphere import make_spheres  # noqa: E402
from jaxdem.device.shapes.superquadric import make_superquadrics  # noqa: E402
from jaxdem.device.state import random_orientations  # noqa: E402

A = 1.5e-6
CUBE = (A, A, A, 8.0, 8.0)
R_EQ = float(volume_equivalent_radius(*CUBE))
R_B = float(bounding_radius(*CUBE))
MAT = Material(surface_energy=0.004)
DT = 0.2 * rayleigh_time(R_EQ, MAT.density, MAT.youngs_modulus, MAT.poisson_ratio)
PHI = 0.15
SPHERE_CHUNKS = 3  # a sphere step costs about a third of a cube step: its chunk runs 3 times a round


def prepare(n, cubes, steps, seed=0, shape_exponent=None, stragglers=DEFAULT_STRAGGLERS, settle=0):
    """A variant built, compiled and warmed up: returns ``chunk()``, which advances it one chunk of ``steps``
    from the same start each time (the same work in every round: a sticky gas left to run on clusters, and its
    buffers regrow, so its step's cost drifts) and returns (seconds, the state reached, buffer regrowths)."""
    L = (n * 4 / 3 * np.pi * R_EQ**3 / PHI) ** (1 / 3)
    dom = Domain(lx=L, ly=L, z_bottom=0.0, z_top=L, periodic_z=True)
    rng = np.random.default_rng(seed)
    pos = random_positions(dom, n, R_B, 0.0, L, rng)
    vel = rng.normal(0.0, 0.3, (n, 3))
    vel -= vel.mean(axis=0)
    q = random_orientations(n, rng)
    if cubes:
        ps = make_superquadrics(pos, CUBE, MAT.density, velocity=vel, orientation=q)
    else:
        ps = make_spheres(pos, R_EQ, MAT.density, velocity=vel)
    sim = make_engine(dom, ForceModel("jkr+vdw"), R_B if cubes else R_EQ, MAT.d_max, skin=0.4 * R_EQ,
                      geometry=pair_geometry("superquadric", shape_exponent=shape_exponent, stragglers=stragglers,
                                           isotropic=True)
                      if cubes else None)
    params = make_params(MAT, DT, gravity=(0, 0, 0))
    start = sim.initial_state(ps, params)
    for _ in range(2):  # compile, and let the buffers settle (a regrown buffer recompiles)
        start = jax.block_until_ready(sim.advance(start, params, steps))
    if settle:  # the gas left to cluster first (its contacts grow: a sticky gas)
        start = jax.block_until_ready(sim.advance(start, params, settle))
    for _ in range(4):  # the start of every timed chunk: one whose chunk regrows nothing
        (s,), grown = advance(sim, [start], params, steps)
        if not grown:
            break
        start = jax.block_until_ready(s)

    def chunk():
        t = time.perf_counter()
        (s,), grown = advance(sim, [start], params, steps)
        s = jax.block_until_ready(s)
        return time.perf_counter() - t, s, grown

    return chunk


def repeated(chunk, k):
    """``chunk`` run k times in a row: (the mean seconds, the last state, the regrowths summed)."""
    def run():
        out = [chunk() for _ in range(k)]
        return float(np.mean([o[0] for o in out])), out[-1][1], sum(o[2] for o in out)
    return run


def timed_in_turns(chunks, repeats):
    """Each variant's chunk times and last state, timed in turns: round 1 runs every variant once, then
    round 2, ... (the variants see the same load). A chunk that regrew a buffer (and so recompiled) has its
    time set to NaN: the medians leave it out. Returns {name: (times, last state, regrowths)}."""
    out = {k: ([], None, 0) for k in chunks}
    for _ in range(repeats):
        for k, chunk in chunks.items():
            dt, s, grown = chunk()
            times, _, g = out[k]
            out[k] = (times + [float("nan") if grown else dt], s, g + grown)
    return out


def stats(s):
    """(mean Newton iterations per pair solved, contacts per particle, fallbacks) of a state's last step."""
    its = int(getattr(s.pair_stats, "iterations", 0))  # spheres: no midway solve (NoStats)
    pairs = max(int(getattr(s.pair_stats, "solved", 1)), 1)
    n = s.particles.position.shape[0]
    return its / pairs, 2 * int(s.contacts) / n, int(getattr(s.pair_stats, "failures", 0))


def arguments(sizes, steps, repeats):
    """--sizes, --steps (a chunk), --repeats (rounds in turns) with these defaults, parsed; the machine printed."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=sizes)
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--settle", type=int, default=0,
                    help="steps the gas runs (and clusters) after the two warm-up chunks, before the timed start")
    ap.add_argument("--unrolled", choices=("auto", "on", "off"), default="auto",
                    help="the cubes' midway solve's first stage written out (on) or a loop (off); auto: as this "
                         "backend takes it (written out off the CPU)")
    args = ap.parse_args()
    if args.unrolled != "auto":
        superquadric.UNROLLED_FIRST_STAGE = args.unrolled == "on"
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on "
          f"{jax.devices()[0].platform}; dt = {DT:.4g} s, volume fraction {PHI}; first stage unrolled: {args.unrolled}")
    return args


def main():
    args = arguments([4000, 32000], 100, 3)
    print("| N | spheres [p-steps/s] | cubes, n = 8 path [p-steps/s] | cube / sphere cost | cubes, n = 8, stragglers "
          "solve [p-steps/s] | cubes, any-n path [p-steps/s] | any-n cube / sphere cost | Newton iterations per "
          "pair per step (last step) | contacts/particle (cubes) | fallbacks | buffer regrowths while timed |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        steps = args.steps if n <= 8000 else max(10, args.steps // 4)
        # the spheres' chunk SPHERE_CHUNKS times a round (its mean taken): each variant's time in a round is then
        # about as long, so that a burst of load on this shared machine weighs on a round's ratio as little as it can
        settle = args.settle
        chunks = {"spheres": repeated(prepare(n, False, steps, settle=settle), SPHERE_CHUNKS),
                  "cubes": prepare(n, True, steps, shape_exponent=8, settle=settle),
                  "solve": prepare(n, True, steps, shape_exponent=8, stragglers="solve", settle=settle),
                  "any_n": prepare(n, True, steps, settle=settle)}
        res = timed_in_turns(chunks, args.repeats)
        per_step = {k: np.asarray(t) / steps for k, (t, _, _) in res.items()}  # [s] a step
        rate = {k: n / np.nanmedian(t) for k, t in per_step.items()}
        ratio = {k: float(np.nanmedian(per_step[k] / per_step["spheres"])) for k in res}
        iters, z, fails = stats(res["cubes"][1])
        grown = " / ".join(str(res[k][2]) for k in ("spheres", "cubes", "solve", "any_n"))
        print(f"| {n} | {rate['spheres']:.3g} | {rate['cubes']:.3g} | {ratio['cubes']:.2f} | {rate['solve']:.3g} "
              f"| {rate['any_n']:.3g} | {ratio['any_n']:.2f} | {iters:.2f} | {z:.2f} | {fails} | {grown} |", flush=True)

if __name__ == "__main__":
    main()
