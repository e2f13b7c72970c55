"""How far the cube step's contact geometry is from a full midway solve, for each ``stragglers`` option (not a test).

    python benchmarks/stragglers_accuracy.py [--cubes 300] [--steps 60] [--out FILE.json]

The work of benchmarks/ab_engines.py (paper cubes, JKR + vdW, a periodic gas at solid fraction 0.15
with random velocities of 0.3 m/s per component: fast collisions, overlaps up to ~5 % of the radius)
is run with each option; at each of ``--steps`` steps the step's pair geometry (3 Newton iterations for
every pair, then the option) is compared with a full solve (up to 30 iterations for every pair) from the
same state and warm starts. Printed per option: the pairs left unconverged per step (the support fallback's
pairs), and over the contacts of the full solve the relative overlap error |delta - delta_full| / delta_full
(how many above 1e-3 and 1e-2, the largest) and the largest change of the normal.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cubes", type=int, default=300)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    import ab_engines
    mods = ab_engines._load(os.path.join(os.path.dirname(__file__), ".."))
    import jax
    import jax.numpy as jnp
    import jaxdem.device.shapes.superquadric as G
    from jaxdem.device.step import kick_drift

    result = {"cubes": args.cubes, "steps": args.steps, "jax": jax.__version__}
    for option in G.STRAGGLERS:
        sim, params, s0 = ab_engines._setup(mods, args.cubes, True, stragglers=option)
        s = jax.block_until_ready(sim.advance(s0, params, 50))
        s = jax.block_until_ready(sim.advance(s, params, 50))
        step = jax.jit(lambda st: sim.step(st, params))

        @jax.jit
        def geometries(st):
            p = st.particles
            moved, motion = kick_drift(sim.domain, sim.geometry, p, params.dt)
            nb, n = st.neighbors, p.position.shape[0]
            valid = nb.i < n
            i, j = jnp.where(valid, nb.i, 0), jnp.where(valid, nb.j, 0)
            d = sim.domain.displacement(moved.position[i], moved.position[j])
            within = valid & (jnp.linalg.norm(d, axis=1) < moved.bounding_radius[i] + moved.bounding_radius[j]
                              + sim.reach)
            candidate = within & ~(st.pair_state[:, G.MID_CLEARANCE] - (motion[i] + motion[j]) > sim.reach)
            pair = (d, moved.orientation[i], moved.shape[i], moved.bounding_radius[i], moved.orientation[j],
                    moved.shape[j], moved.bounding_radius[j], sim.reach, st.pair_state)
            full, _, conv_full, _ = G.superquadric_pair(*pair, mask=candidate, max_iterations=30, max_iterations_warm=30,
                                                        exponent=8)
            got, _, conv, _ = G.superquadric_pair(*pair, mask=candidate, max_iterations=G.NEWTON_COLD_PER_STEP,
                                                  staged=True, exponent=8, stragglers=option)
            return full, conv_full, got, conv, candidate

        rel, dn, unconverged = [], [], 0
        for _ in range(args.steps):
            full, conv_full, got, conv, candidate = geometries(s)
            conv_full, conv, candidate = np.asarray(conv_full), np.asarray(conv), np.asarray(candidate)
            o_full, o = np.asarray(full.overlap), np.asarray(got.overlap)
            unconverged += int(np.sum(candidate & ~conv))
            contact = candidate & conv_full & (o_full > 0)
            rel += list(np.abs(o[contact] - o_full[contact]) / o_full[contact])
            dn += list(np.linalg.norm(np.asarray(got.normal)[contact] - np.asarray(full.normal)[contact], axis=1))
            s = step(s)
        if int(s.status) != 0:
            raise SystemExit(f"the run stopped (status {int(s.status)})")
        rel, dn = np.asarray(rel), np.asarray(dn)
        result[option] = {"fallback_pairs_per_step": round(unconverged / args.steps, 2), "contacts": int(rel.size),
                          "overlap_error_above_1e-3": int(np.sum(rel > 1e-3)),
                          "overlap_error_above_1e-2": int(np.sum(rel > 1e-2)),
                          "largest_relative_overlap_error": float(rel.max()), "largest_normal_change": float(dn.max())}
        print(option, json.dumps(result[option]), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
