"""The neighbour search under size ratios: pairs listed and cell-search candidates examined per particle, and
particle-steps/s, for a lognormal bed (d90/d10 about 3) and a bimodal blend (size ratio 5) against a
monodisperse bed of the same count, interleaved in one process.

    python benchmarks/bench_polydisperse.py [N]

Each bed: N JKR + vdW spheres placed at once (overlap-free, random) at a solid fraction of 0.3 in a
periodic box, small random velocities, no gravity (a loose bed's neighbourhoods without the minutes a pour
takes); the cell list's cells have the edge of the largest particle's reach (2 r_max + D_max + skin).
Prints one markdown row per bed:
| bed | N | d_max/d_min | listed pairs / particle | candidates / particle | needed pairs / particle | list builds / 1000 steps
| p-steps/s | / mono |
(needed: pairs within r_i + r_j + D_max + skin of each other, what a list of per-pair reaches would hold).
"""
import sys
import time

import numpy as np

import jaxdem  # noqa: F401  (float64)
from jaxdem.host.case_engine import build
from jaxdem.host.config import load_case
from jaxdem.host.initial_state import initial_state_of, params_of

N = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
STEPS, REPEATS, PHI = 200, 5, 0.3

BEDS = {
    "mono d = 3 um": "radius = 1.5e-6",
    "lognormal d50 = 3 um, gsd 1.54 (d90/d10 ~ 3)": 'size_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.54',
    "bimodal 1 um + 5 um, 50/50 by volume": 'size_distribution = "table"\n'
                                            "size_classes = [[1.0e-6, 1.02e-6, 50.0], [5.0e-6, 5.1e-6, 50.0]]",
}


def case_text(extra, side):
    return f"""
[run]
duration = 1e-6
dt = 1e-9
chunk_steps = {STEPS}
snapshots = 0
progress = false
[material]
surface_energy = 0.004
[particles]
count = {N}
{extra}
[domain]
lx = {side}
ly = {side}
lz = {side}
gravity = [0.0, 0.0, 0.0]
[insertion]
v_ad = 0.0
v_vf = 0.3
"""


def bed(extra):
    probe = load_case(case_text(extra, 1e-3), is_text=True)
    side = (N * probe.resolved.particle_volume / PHI) ** (1 / 3)
    case = load_case(case_text(extra, side), is_text=True)
    eng, params = build(case), params_of(case)
    return case, eng, params, initial_state_of(case, eng, params)


def needed_pairs(case, s):
    x, r = np.asarray(s.particles.position), np.asarray(s.particles.radius)
    from scipy.spatial import cKDTree
    d = case["domain"]
    box = [d["lx"], d["ly"], 10 * d["lz"]]
    tree = cKDTree(np.mod(x, box), boxsize=box)
    pairs = tree.query_pairs(case.resolved.list_reach, output_type="ndarray")
    extra = case.resolved.interaction_range + case["neighbors"]["skin"] * case.resolved.radius
    dx = x[pairs[:, 1]] - x[pairs[:, 0]]
    dx[:, :2] -= np.round(dx[:, :2] / box[:2]) * box[:2]
    dist = np.linalg.norm(dx, axis=1)
    return int(np.sum(dist < r[pairs[:, 0]] + r[pairs[:, 1]] + extra))


def main():
    beds = {name: bed(extra) for name, extra in BEDS.items()}
    states = {}
    for name, (case, eng, params, s) in beds.items():
        states[name] = eng.advance(s, params, STEPS)  # compile, lists grown to the bed
    times = {name: [] for name in beds}
    builds0 = {name: int(st.neighbors.n_builds) for name, st in states.items()}
    for _ in range(REPEATS):
        for name, (case, eng, params, _) in beds.items():
            t = time.perf_counter()
            states[name] = eng.advance(states[name], params, STEPS)
            states[name].particles.position.block_until_ready()
            times[name].append(time.perf_counter() - t)
    rows = ["| bed | N | d_max/d_min | listed pairs / particle | candidates / particle | needed pairs / particle "
            "| list builds / 1000 steps | p-steps/s | / mono |", "|---|---|---|---|---|---|---|---|---|"]
    mono = None
    for name, (case, eng, params, _) in beds.items():
        s = states[name]
        r = np.asarray(s.particles.radius)
        rate = N * STEPS / float(np.median(times[name]))
        mono = mono or rate
        listed = int(s.neighbors.n_pairs) / N
        cands = s.neighbors.candidate_capacity / N
        builds = (int(s.neighbors.n_builds) - builds0[name]) * 1000 / (REPEATS * STEPS)
        rows.append(f"| {name} | {N} | {r.max() / r.min():.2f} | {listed:.1f} | {cands:.0f} | "
                    f"{needed_pairs(case, s) / N:.1f} | {builds:.1f} | {rate:.3g} | {rate / mono:.2f} |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
