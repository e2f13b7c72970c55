"""Throughput of the sphere engine: particle-steps per second (not a timed test).

Work: N spheres of the paper's material (r = 1.82 um, gamma = 0.004 J/m^2) at packing fraction
0.3 in a fully periodic box, random velocities (sigma 0.3 m/s), dt = 0.2 Rayleigh time, neighbour
rebuilds included, compile excluded. jaxdem runs two models: JKR + vdW (its list reaches
2r + D_max + skin) and JKR alone (full physics: damping, tangential spring, rolling; reach 2r + skin,
as the references'). References on the same positions and velocities, in the same run:
  * jax-md soft-sphere neighbour-list force with NVE (the floor of an XLA neighbour-list step),
    timed in turns with jaxdem's two engines, one chunk each per round: the ratios are medians of
    the rounds' time ratios, so a drift of the shared machine falls on all three alike;
  * LAMMPS pair_style granular (jkr, damping viscoelastic, tangential mindlin) on 1 and 2
    MPI ranks, if `lmp` and `mpiexec` are found (pip install lammps mpich).

    python benchmarks/bench_spheres.py [--sizes 4000 32000] [--steps 200] [--repeats 5] [--no-lammps]
"""
from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import jaxdem  # noqa: E402
from jaxdem.device.contact.force_model import ForceModel  # noqa: E402
from jaxdem.device.domain import Domain  # noqa: E402
from jaxdem.device.forces import make_params  # noqa: E402
from jaxdem.host.insertion import random_positions  # noqa: E402
from jaxdem.device.materials import Material, rayleigh_time  # noqa: E402
from jaxdem.device.engine import make_engine  # noqa: E402
from jaxdem.device.shapes.sphere import make_spheres  # noqa: E402

R = 1.82e-6
MAT = Material(surface_energy=0.004)
DT = 0.2 * rayleigh_time(R, MAT.density, MAT.youngs_modulus, MAT.poisson_ratio)


def system(n, seed=0):
    L = (n * 4 / 3 * np.pi * R**3 / 0.3) ** (1 / 3)
    dom = Domain(lx=L, ly=L, z_bottom=0.0, z_top=L, periodic_z=True)
    rng = np.random.default_rng(seed)
    pos = random_positions(dom, n, R, 0.0, L, rng)
    vel = rng.normal(0.0, 0.3, (n, 3))
    return dom, pos, vel - vel.mean(axis=0)


def jaxdem_chunk(dom, pos, vel, steps, model):
    """(run: () -> seconds of one chunk of ``steps``, stats: () -> dict) of jaxdem's engine for ``model``:
    "jkr+vdw" (the list reaches 2r + D_max + skin) or "jkr" (2r + skin: jax-md's and LAMMPS's reach).
    Overflow recovered (``advance``); compiled and warmed up before it is returned."""
    sim = make_engine(dom, ForceModel(model), R, MAT.d_max, skin=0.4 * R)
    params = make_params(MAT, DT, gravity=(0, 0, 0))
    box = [sim.initial_state(make_spheres(pos, R, MAT.density, velocity=vel), params)]
    for _ in range(2):  # compile, grow what the first chunks need
        box[0] = jax.block_until_ready(sim.advance(box[0], params, steps))
    builds0 = int(box[0].neighbors.n_builds)
    done = [0]

    def run():
        t = time.perf_counter()
        box[0] = jax.block_until_ready(sim.advance(box[0], params, steps))
        done[0] += steps
        return time.perf_counter() - t

    def stats():
        s = box[0]
        return {"contacts_per_particle": 2 * int(s.contacts) / len(pos),
                "rebuilds_per_step": (int(s.neighbors.n_builds) - builds0) / max(done[0], 1)}
    return run, stats


def jax_md_chunk(dom, pos, vel, steps):
    """run: () -> seconds of one chunk of jax-md's soft-sphere neighbour-list NVE step (reach 2r + skin)."""
    from jax_md import energy, simulate, space
    L = dom.lx
    disp, shift = space.periodic(L)
    sigma = 2 * R
    nbr_fn, e_fn = energy.soft_sphere_neighbor_list(disp, L, sigma=sigma, epsilon=1e-12, dr_threshold=0.4 * R,
                                                    fractional_coordinates=False)
    nbrs = nbr_fn.allocate(jnp.asarray(pos))
    mass = MAT.density * 4 / 3 * np.pi * R**3
    init, apply = simulate.nve(e_fn, shift, dt=DT)
    st = init(jax.random.PRNGKey(0), jnp.asarray(pos), 0.0, mass=mass, neighbor=nbrs)
    st = st.set(momentum=jnp.asarray(vel) * mass)

    @jax.jit
    def chunk(st, nbrs):
        def body(c, _):
            st, nbrs = c
            st = apply(st, neighbor=nbrs)
            return (st, nbrs.update(st.position)), None
        return jax.lax.scan(body, (st, nbrs), None, length=steps)[0]

    box = [jax.block_until_ready(chunk(st, nbrs))]

    def run():
        start = box[0]
        for attempt in range(1, 6):
            t = time.perf_counter()
            out = jax.block_until_ready(chunk(*start))
            took = time.perf_counter() - t
            if not bool(out[1].did_buffer_overflow):
                box[0] = out
                return took
            # overflowed: a larger list at the chunk's start, compiled by an untimed run, then the chunk redone
            start = (start[0], nbr_fn.allocate(start[0].position, extra_capacity=4 * attempt))
            jax.block_until_ready(chunk(*start))
        raise RuntimeError("jax-md's neighbour list kept overflowing")
    return run


LAMMPS_IN = """units si
atom_style sphere
atom_modify map array
boundary p p p
comm_modify vel yes
read_data {data}
pair_style granular
pair_coeff * * jkr {E} {eta} {nu} {gamma} damping viscoelastic tangential mindlin NULL 1.0 {mu}
neighbor {skin} bin
neigh_modify delay 0 every 1 check yes
fix 1 all nve/sphere
timestep {dt}
compute c all pair/local dist
thermo 0
run {steps}
run {steps}
"""


def bench_lammps(dom, pos, vel, steps, ranks):
    lmp = shutil.which("lmp") or os.path.join(os.path.dirname(sys.executable), "lmp")
    mpiexec = shutil.which("mpiexec") or os.path.join(os.path.dirname(sys.executable), "mpiexec")
    if not (os.path.exists(lmp) and os.path.exists(mpiexec)):
        return None, "lmp/mpiexec not found (pip install lammps mpich)"
    L = dom.lx
    with tempfile.TemporaryDirectory() as d:
        data = os.path.join(d, "spheres.data")
        with open(data, "w") as fh:
            fh.write(f"spheres\n\n{len(pos)} atoms\n1 atom types\n0 {L} xlo xhi\n0 {L} ylo yhi\n0 {L} zlo zhi\n\nAtoms\n\n")
            for k, (x, y, z) in enumerate(pos):
                fh.write(f"{k + 1} 1 {2 * R} {MAT.density} {x} {y} {z}\n")
            fh.write("\nVelocities\n\n")
            for k, (u, v, w) in enumerate(vel):
                fh.write(f"{k + 1} {u} {v} {w} 0 0 0\n")
        inp = os.path.join(d, "in.bench")
        with open(inp, "w") as fh:
            fh.write(LAMMPS_IN.format(data=data, E=MAT.youngs_modulus, eta=0.5, nu=MAT.poisson_ratio,
                                      gamma=MAT.surface_energy, mu=MAT.friction, skin=0.4 * R, dt=DT, steps=steps))
        env = dict(os.environ)
        env["LD_LIBRARY_PATH"] = os.path.join(os.path.dirname(os.path.dirname(mpiexec)), "lib") + ":" + env.get(
            "LD_LIBRARY_PATH", "")
        out = subprocess.run([mpiexec, "-n", str(ranks), lmp, "-in", inp, "-log", os.path.join(d, "log")],
                             capture_output=True, text=True, env=env, cwd=d)
        loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", out.stdout)
        if not loops:
            return None, out.stdout[-800:] + out.stderr[-800:]
        t = float(loops[-1][0])  # the second run: neighbour lists and memory already set up
        nb = re.findall(r"Total # of neighbors = (\d+)", out.stdout)
        return len(pos) * steps / t, (int(nb[-1]) / len(pos) if nb else None)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[4000, 32000])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-lammps", action="store_true")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} "
          f"on {jax.devices()[0].platform}; dt = {DT:.4g} s")
    rows = []
    for n in args.sizes:
        dom, pos, vel = system(n)
        steps = args.steps if n <= 8000 else max(20, args.steps // 4)
        runs = {"jkr+vdw": jaxdem_chunk(dom, pos, vel, steps, "jkr+vdw"), "jkr": jaxdem_chunk(dom, pos, vel, steps, "jkr")}
        md = jax_md_chunk(dom, pos, vel, steps)
        times = {"jkr+vdw": [], "jkr": [], "jax_md": []}
        for _ in range(args.repeats):  # interleaved: a drift of the machine falls on all three alike
            for k, (run, _) in runs.items():
                times[k].append(run())
            times["jax_md"].append(md())
        rate = {k: n * steps / float(np.median(v)) for k, v in times.items()}
        ratio = {k: float(np.median(np.asarray(times["jax_md"]) / np.asarray(times[k]))) for k in runs}
        lmp = {} if args.no_lammps else {k: bench_lammps(dom, pos, vel, steps, k) for k in (1, 2)}
        vdw, jkr = runs["jkr+vdw"][1](), runs["jkr"][1]()  # each engine's counts, read once
        row = {"N": n, "jaxdem": rate["jkr+vdw"], "jaxdem_jkr": rate["jkr"], "jax_md": rate["jax_md"],
               "jaxdem_over_jax_md": ratio["jkr+vdw"], "jkr_over_jax_md": ratio["jkr"],
               "contacts_per_particle": vdw["contacts_per_particle"], "rebuilds_per_step": vdw["rebuilds_per_step"],
               "jkr_contacts_per_particle": jkr["contacts_per_particle"],
               "jkr_rebuilds_per_step": jkr["rebuilds_per_step"],
               "lammps_1": lmp.get(1, (None,))[0], "lammps_2": lmp.get(2, (None,))[0],
               "lammps_neighbors_per_particle": lmp.get(2, (None, None))[1] if lmp.get(2, (None,))[0] else None}
        for k in (1, 2):
            if k in lmp and lmp[k][0] is None:
                print(f"LAMMPS {k} rank(s) did not run: {lmp[k][1]}")
        rows.append(row)
        print(row, flush=True)
    f = lambda x: f"{x:.3g}" if x else "n/a"  # noqa: E731
    print("\n| N | jaxdem JKR + vdW [p-steps/s] | jaxdem JKR (reach 2r + skin) | jax-md soft sphere | JKR + vdW / jax-md "
          "| JKR / jax-md | contacts/particle (JKR + vdW, JKR) | rebuilds/step (JKR + vdW, JKR) | LAMMPS 1 rank "
          "| LAMMPS 2 ranks | JKR / LAMMPS-2 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        lam = r["jaxdem_jkr"] / r["lammps_2"] if r["lammps_2"] else None
        print(f"| {r['N']} | {f(r['jaxdem'])} | {f(r['jaxdem_jkr'])} | {f(r['jax_md'])} | {r['jaxdem_over_jax_md']:.2f} "
              f"| {r['jkr_over_jax_md']:.2f} | {r['contacts_per_particle']:.2f}, {r['jkr_contacts_per_particle']:.2f} "
              f"| {r['rebuilds_per_step']:.3f}, {r['jkr_rebuilds_per_step']:.3f} | {f(r['lammps_1'])} "
              f"| {f(r['lammps_2'])} | {f(lam)} |")


if __name__ == "__main__":
    main()
