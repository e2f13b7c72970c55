"""Interleaved A/B of two source trees' step in one process (not a timed test).

Each tree's `jaxdem` is imported in turn into this process (the modules of the first are taken
out of sys.modules before the second is imported; the compiled chunks of both stay alive), then
the same work is timed A, B, A, B, ... so that drifts of a shared machine fall on both alike.

Work: N_s JKR + vdW spheres at packing 0.3 and N_c paper cubes (n1 = n2 = 8 path) at 0.15 in
fully periodic boxes with random velocities (as bench_spheres.py / bench_cubes.py; ``--walls``: between a
floor and a lid under gravity, the walls' contacts in the step too), one chunk
of `--steps` steps from the same start state each repeat, compile excluded. Prints per-chunk
medians, the B/A ratio per pair (median, min, max) and whether the two trees' end states agree.

    python benchmarks/ab_engines.py --a /path/to/old/checkout --b . [--spheres 4000] [--cubes 300]
        [--stragglers-a solve] [--stragglers-b next_step]  (the cube geometry's option, per tree) [--walls]
"""
from __future__ import annotations

import argparse
import importlib
import inspect
import os
import sys
import time

import numpy as np


def _module(tree, name):
    """jaxdem's module `name` in the tree's layout: jaxdem/device/ and jaxdem/host/ (this tree) or flat (before)."""
    for side in ("device", "host"):
        base = os.path.join(tree, "jaxdem", side, *name.split("."))
        if os.path.exists(base + ".py") or os.path.isdir(base):
            return importlib.import_module(f"jaxdem.{side}.{name}")
    return importlib.import_module(f"jaxdem.{name}")


def _load(tree):
    for k in [k for k in sys.modules if k == "jaxdem" or k.startswith("jaxdem.")]:
        del sys.modules[k]
    sys.path.insert(0, os.path.abspath(tree))
    try:
        mods = {m: _module(tree, m) for m in
                ("contact.force_model", "domain", "forces", "insertion", "materials", "shapes.superquadric",
                 "state")}
        try:  # the engine's constructor: make_engine, or Simulation in trees before it
            mods["make_engine"] = _module(tree, "engine").make_engine
        except ModuleNotFoundError:
            mods["make_engine"] = importlib.import_module("jaxdem.simulate").Simulation
        try:  # the shape families: one file each under shapes/, or the factories in state.py before it
            mods["pair_geometry"] = _module(tree, "shapes").pair_geometry
            mods["make_spheres"] = _module(tree, "shapes.sphere").make_spheres
            mods["make_superquadrics"] = mods["shapes.superquadric"].make_superquadrics
        except (ModuleNotFoundError, AttributeError):
            mods["make_spheres"], mods["make_superquadrics"] = mods["state"].make_spheres, mods["state"].make_superquadrics
            try:
                mods["pair_geometry"] = _module(tree, "contact.geometry").pair_geometry
            except ModuleNotFoundError:
                pass
    finally:
        sys.path.pop(0)
    assert os.path.abspath(mods["domain"].__file__).startswith(os.path.abspath(tree)), mods["domain"].__file__
    return mods


def _setup(mods, n, cubes, seed=0, stragglers=None, walls=False, precision="double"):
    """(engine, params, state at t = 0) of the work: N spheres or paper cubes in a periodic box
    (stragglers: the cube geometry's option, trees that have it; None: its default; walls: between a floor
    and a lid, periodic in x and y only, under gravity; precision: the force model's, trees that have it)."""
    M = mods
    mat = M["materials"].Material(surface_energy=0.004)
    cube = (1.5e-6, 1.5e-6, 1.5e-6, 8.0, 8.0)
    r_eq = float(M["shapes.superquadric"].volume_equivalent_radius(*cube)) if cubes else 1.82e-6
    r_b = float(M["shapes.superquadric"].bounding_radius(*cube)) if cubes else r_eq
    phi = 0.15 if cubes else 0.3
    dt = 0.2 * M["materials"].rayleigh_time(r_eq, mat.density, mat.youngs_modulus, mat.poisson_ratio)
    L = (n * 4 / 3 * np.pi * r_eq**3 / phi) ** (1 / 3)
    dom = M["domain"].Domain(lx=L, ly=L, z_bottom=0.0, z_top=L, periodic_z=not walls)
    rng = np.random.default_rng(seed)
    pos = M["insertion"].random_positions(dom, n, r_b, 0.0, L, rng)
    vel = rng.normal(0.0, 0.3, (n, 3))
    vel -= vel.mean(axis=0)
    if cubes:
        q = M["state"].random_orientations(n, rng)
        ps = M["make_superquadrics"](pos, cube, mat.density, velocity=vel, orientation=q)
    else:
        ps = M["make_spheres"](pos, r_eq, mat.density, velocity=vel)
    if "geometry" in inspect.signature(M["make_engine"]).parameters:  # trees with pluggable pair geometries
        option = {} if stragglers is None else {"stragglers": stragglers}
        geometry = None
        if cubes:  # the paper's cubes as a case builds them: isotropic rotation in the trees that have it
            try:
                geometry = M["pair_geometry"]("superquadric", shape_exponent=8, isotropic=True, **option)
            except TypeError:
                geometry = M["pair_geometry"]("superquadric", shape_exponent=8, **option)
        shape = {"geometry": geometry}
    else:
        shape = {"superquadric": cubes, "shape_exponent": 8 if cubes else None}
    model = (M["contact.force_model"].ForceModel("jkr+vdw") if precision == "double" else
             M["contact.force_model"].ForceModel("jkr+vdw", precision=precision))
    sim = M["make_engine"](dom, model, r_b, mat.d_max,
                           skin=(0.4 if cubes else 0.3) * r_eq, **shape)
    params = M["forces"].make_params(mat, dt, gravity=(0, 0, -9.81 if walls else 0))
    return sim, params, sim.initial_state(ps, params)


def _workload(mods, n, cubes, steps, seed=0, stragglers=None, walls=False):
    import jax
    sim, params, s0 = _setup(mods, n, cubes, seed, stragglers, walls)
    s1 = jax.block_until_ready(sim.advance(s0, params, steps))  # compile; grow what overflows
    s1 = jax.block_until_ready(sim.advance(s1, params, steps))
    start = s1

    def once():
        t = time.perf_counter()
        out = jax.block_until_ready(sim.advance(start, params, steps))
        return time.perf_counter() - t, np.asarray(out.particles.position)
    return once


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--a", required=True, help="source tree A (the baseline)")
    ap.add_argument("--b", required=True, help="source tree B")
    ap.add_argument("--spheres", type=int, default=4000)
    ap.add_argument("--cubes", type=int, default=300)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--stragglers-a", default=None, help="tree A's cube geometry option stragglers (default: its default)")
    ap.add_argument("--stragglers-b", default=None, help="the same for tree B (e.g. next_step)")
    ap.add_argument("--walls", action="store_true", help="between a floor and a lid (z not periodic, gravity on)")
    args = ap.parse_args()
    work = {}
    for label, tree, option in (("A", args.a, args.stragglers_a), ("B", args.b, args.stragglers_b)):
        mods = _load(tree)
        work[label] = {"spheres": _workload(mods, args.spheres, False, args.steps, walls=args.walls),
                       "cubes": _workload(mods, args.cubes, True, args.steps, stragglers=option, walls=args.walls)}
    print(f"A = {args.a} (stragglers {args.stragglers_a or 'default'}), B = {args.b} (stragglers "
          f"{args.stragglers_b or 'default'}); {args.steps} steps a chunk, {args.repeats} interleaved repeats"
          + ("; floor and lid" if args.walls else "; periodic box"))
    for kind, n in (("spheres", args.spheres), ("cubes", args.cubes)):
        ta, tb, ends = [], [], {}
        for _ in range(args.repeats):
            for label, times in (("A", ta), ("B", tb)):
                t, x = work[label][kind]()
                times.append(t)
                ends[label] = x
        ta, tb = np.asarray(ta), np.asarray(tb)
        ratio = tb / ta
        dx = float(np.max(np.abs(ends["A"] - ends["B"])))
        print(f"{kind:8s} N = {n:6d}: A {np.median(ta) / args.steps * 1e3:.3f} ms/step, "
              f"B {np.median(tb) / args.steps * 1e3:.3f} ms/step, B/A median {np.median(ratio):.3f} "
              f"(min {ratio.min():.3f}, max {ratio.max():.3f}); end positions max |A - B| = {dx:.3g} m")


if __name__ == "__main__":
    main()
