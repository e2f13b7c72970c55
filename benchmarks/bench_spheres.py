"""Throughput of the sphere engine: particle-steps per second (not a timed test).

Work: N JKR + vdW spheres of the paper's material (r = 1.82 um, gamma = 0.004 J/m^2) at
packing fraction 0.3 in a fully periodic box, random velocities (sigma 0.3 m/s),
dt = 0.2 Rayleigh time, neighbour rebuilds included, compile excluded, median of repeats.
References on the same positions and velocities, in the same run:
  * jax-md soft-sphere neighbour-list force with NVE (a floor for the neighbour machinery);
  * LAMMPS pair_style granular (jkr, damping viscoelastic, tangential mindlin) on 1 and 2
    MPI ranks, if `lmp` and `mpiexec` are found (pip install lammps mpich).

    python benchmarks/bench_spheres.py [--sizes 4000 32000] [--steps 200] [--repeats 3]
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


def bench_jaxdem(dom, pos, vel, steps, repeats):
    sim = make_engine(dom, ForceModel("jkr+vdw"), R, MAT.d_max, skin=0.4 * R)
    params = make_params(MAT, DT, gravity=(0, 0, 0))
    s = sim.initial_state(make_spheres(pos, R, MAT.density, velocity=vel), params)
    s = jax.block_until_ready(sim.advance(s, params, steps))  # compile + warm-up
    times, builds0 = [], int(s.neighbors.n_builds)
    for _ in range(repeats):
        t = time.perf_counter()
        s = jax.block_until_ready(sim.advance(s, params, steps))
        times.append(time.perf_counter() - t)
    builds = (int(s.neighbors.n_builds) - builds0) / (repeats * steps)
    return len(pos) * steps / np.median(times), 2 * int(s.contacts) / len(pos), builds, s.neighbors.capacity


def bench_jax_md(dom, pos, vel, steps, repeats):
    from jax_md import energy, partition, simulate, space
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

    st, nbrs = jax.block_until_ready(chunk(st, nbrs))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        st, nbrs = jax.block_until_ready(chunk(st, nbrs))
        times.append(time.perf_counter() - t)
    assert not bool(nbrs.did_buffer_overflow)
    return len(pos) * steps / np.median(times)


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
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-lammps", action="store_true")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} "
          f"on {jax.devices()[0].platform}; dt = {DT:.4g} s")
    rows = []
    for n in args.sizes:
        dom, pos, vel = system(n)
        steps = args.steps if n <= 8000 else max(20, args.steps // 4)
        rate, z, builds, m = bench_jaxdem(dom, pos, vel, steps, args.repeats)
        md = bench_jax_md(dom, pos, vel, steps, args.repeats)
        lmp = {} if args.no_lammps else {k: bench_lammps(dom, pos, vel, steps, k) for k in (1, 2)}
        row = {"N": n, "jaxdem": rate, "contacts_per_particle": z, "rebuilds_per_step": builds, "jax_md": md,
               "lammps_1": lmp.get(1, (None,))[0], "lammps_2": lmp.get(2, (None,))[0],
               "lammps_neighbors_per_particle": lmp.get(2, (None, None))[1] if lmp.get(2, (None,))[0] else None}
        for k in (1, 2):
            if k in lmp and lmp[k][0] is None:
                print(f"LAMMPS {k} rank(s) did not run: {lmp[k][1]}")
        rows.append(row)
        print(row, flush=True)
    print("\n| N | jaxdem [p-steps/s] | contacts/particle | rebuilds/step | jax-md soft sphere | LAMMPS 1 rank | "
          "LAMMPS 2 ranks | jaxdem / LAMMPS-2 |")
    print("|---|---|---|---|---|---|---|---|")
    f = lambda x: f"{x:.3g}" if x else "n/a"  # noqa: E731
    for r in rows:
        ratio = r["jaxdem"] / r["lammps_2"] if r["lammps_2"] else None
        print(f"| {r['N']} | {f(r['jaxdem'])} | {r['contacts_per_particle']:.2f} | {r['rebuilds_per_step']:.3f} | "
              f"{f(r['jax_md'])} | {f(r['lammps_1'])} | {f(r['lammps_2'])} | {f(ratio)} |")


if __name__ == "__main__":
    main()
