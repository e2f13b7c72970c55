"""Particle-steps per second of multi-sphere clump cubes against the superquadric cube and the sphere of
the same volume, interleaved in one process (a falling, colliding gas in a periodic box: JKR + vdW).

    python benchmarks/bench_clumps.py [N] [spheres_per_edge ...]

Prints one markdown row per shape: | shape | N | contacts per pair | p-steps/s | / spheres |.
"""
import sys
import time

import numpy as np

import jaxdem  # noqa: F401  (float64)
from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.domain import Domain
from jaxdem.device.engine import make_engine
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material
from jaxdem.device.shapes import pair_geometry
from jaxdem.device.shapes.clump import cube_template
from jaxdem.device.shapes.sphere import make_spheres
from jaxdem.device.shapes.superquadric import make_superquadrics, volume_equivalent_radius
from jaxdem.device.state import random_orientations

N = int(sys.argv[1]) if len(sys.argv) > 1 else 300
PER_EDGE = [int(v) for v in sys.argv[2:]] or [2]
EDGE, SPACING, STEPS, REPEATS = 3e-6, 5.2e-6, 200, 5
PAIRS = 8 * N  # every shape's list allocated alike and ample: no regrowth (a recompile) inside the timing


def engines():
    rng = np.random.default_rng(0)
    side = int(np.ceil(N ** (1 / 3)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:N]
    pos = (g + 0.5) * SPACING + rng.uniform(-0.3, 0.3, g.shape) * 1e-6
    vel, q = rng.normal(0, 0.3, pos.shape), random_orientations(N, rng)
    mat = Material(surface_energy=0.004)
    dom = Domain(lx=side * SPACING, ly=side * SPACING, z_bottom=0.0, z_top=side * SPACING + 10e-6)
    params = make_params(mat, dt=2e-9, gravity=(0, 0, -9.81))
    out = {}
    r_eq = float(volume_equivalent_radius(EDGE / 2, EDGE / 2, EDGE / 2, 8.0, 8.0))
    ps = make_spheres(pos, r_eq, mat.density, velocity=vel)
    eng = make_engine(dom, ForceModel("jkr+vdw"), max_radius=r_eq, d_max=mat.d_max, skin=0.3 * r_eq)
    out["sphere"] = (eng, eng.initial_state(ps, params, pair_capacity=PAIRS), 1)
    ps = make_superquadrics(pos, [EDGE / 2] * 3 + [8.0, 8.0], mat.density, velocity=vel, orientation=q)
    eng = make_engine(dom, ForceModel("jkr+vdw"), max_radius=float(ps.bounding_radius[0]), d_max=mat.d_max,
                      skin=0.5e-6, geometry=pair_geometry("superquadric", shape_exponent=8, isotropic=True))
    out["superquadric cube"] = (eng, eng.initial_state(ps, params, pair_capacity=PAIRS), 1)
    for n in PER_EDGE:
        fam = pair_geometry("clump", **dict(zip(("offsets", "radii"), cube_template(EDGE, n))))
        ps = fam.particles(pos, mat.density, velocity=vel, orientation=q)
        eng = make_engine(dom, ForceModel("jkr+vdw"), max_radius=fam.bounding_radius(), d_max=mat.d_max,
                          skin=0.5e-6, geometry=fam)
        out[f"clump cube {n}x{n}x{n}"] = (eng, eng.initial_state(ps, params, pair_capacity=PAIRS), fam.contacts_per_pair)
    return out, params


def main():
    found, params = engines()
    times = {k: [] for k in found}
    states = {k: v[1] for k, v in found.items()}
    for k, (eng, _, _) in found.items():  # compile and warm
        for _ in range(2):
            states[k] = eng.advance(states[k], params, STEPS)
    for _ in range(REPEATS):  # interleaved
        for k, (eng, _, _) in found.items():
            t = time.perf_counter()
            states[k] = eng.advance(states[k], params, STEPS)
            times[k].append(time.perf_counter() - t)
    rate = {k: N * STEPS / float(np.median(v)) for k, v in times.items()}
    print("| shape | N | contacts per pair | p-steps/s | / spheres |\n|---|---|---|---|---|")
    for k, (_, _, c) in found.items():
        print(f"| {k} | {N} | {c} | {rate[k]:.3g} | {rate[k] / rate['sphere']:.3f} |")


if __name__ == "__main__":
    main()
