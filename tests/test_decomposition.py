"""One case over several devices: the slab decomposition against the one-device run.

Every check runs in one subprocess with four forced CPU devices (``--xla_force_host_platform_device_count``
must be set before JAX starts), which prints one JSON line of measurements:

- a falling column of 350 spheres, 4 chunks of 50 steps, on 4 devices: the same neighbour pairs and
  contacts as the one-device run after every chunk, positions equal to 1e-9 of the radius, particles
  handed between devices and across the periodic seam on the way;
- 128 paper cubes (n = 8) in the same way on 2 devices, where a slab's two neighbours are one slab (four
  slabs are the spheres' check: the exchange and migration code is the same for every shape; two slabs of
  spheres are the two-process run's below): the same contacts after every chunk.
  Their positions are compared with what round-off does to the one-device run itself: the same run with
  every velocity multiplied by 1 + 1e-15 (a midway-solve decision taken one way or the other moves a cube
  by ~1e-4 of its radius within 100 steps; measured), so the decomposed run must stay within twice that;
- a run that blows up stops with the same step and particle on 4 devices as on one.

And one run over two processes (``jaxdem run --coordinator ... --num-processes 2``, one CPU device each,
gloo collectives, the driver's slab decomposition over 2 devices): the small poured case's end state as
the one-device run's through ``run_batch`` (the driver, insertion, outputs) in the test's own process (its
step, contacts and positions to 1e-9 of the radius), its files written once, by process 0.
"""
import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest

from helpers import R, SMALL_CASE

SCRIPT = textwrap.dedent('''
    import json
    import numpy as np, jax, jax.numpy as jnp
    from helpers import build, build_superquadrics, R
    from jaxdem.device._pytree import replace
    from jaxdem.device.decomposition import slab_decomposition
    from jaxdem.device.engine import SimulationFailure, advance
    from jaxdem.device.state import random_orientations
    out = {"devices": len(jax.devices())}

    def pair_set(s):
        i, j = np.asarray(s.neighbors.i), np.asarray(s.neighbors.j)
        n = s.particles.position.shape[0]
        return set(zip(i[i < n].tolist(), j[i < n].tolist()))

    def one_device(eng, params, s, chunks, steps):
        states = [s]
        for _ in range(chunks):
            (s,), _ = advance(eng, [s], params, steps)
            states.append(s)
        return states

    def compare(slabs, params, ref, steps, lists=True):
        eng = slabs.engine
        s, rec = ref[0], dict(same_contacts=True, same_pairs=True, dx=0.0, migrated=0, seam=0)
        for r in ref[1:]:
            x0 = np.asarray(s.particles.position)
            (s,), _ = slabs.advance([s], params, steps)
            x1 = np.asarray(s.particles.position)
            rec["seam"] += int(np.sum(np.abs(x1[:, :2] - x0[:, :2]) > 0.5 * eng.domain.lx))
            rec["migrated"] += slabs.last_chunk["migrated"]
            rec["same_contacts"] &= (int(s.contacts), int(s.wall_contacts)) == (int(r.contacts), int(r.wall_contacts))
            if lists:
                rec["same_pairs"] &= pair_set(s) == pair_set(r)
            rec["dx"] = max(rec["dx"], float(np.abs(x1 - np.asarray(r.particles.position)).max()))
        return rec

    # spheres: a column falling onto the bottom plate
    rng = np.random.default_rng(0)
    nx, nz = 5, 14
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    box = (nx * 2.3 * R, nx * 2.3 * R, nz * 2.6 * R + 10 * R)
    pos = (g + 0.5) * 2.3 * R + rng.uniform(-0.1, 0.1, g.shape) * R
    pos[:, 2] += 0.2 * R
    pos[:, 0] = (pos[:, 0] - 1.1 * R) % box[0]  # a row of spheres on the periodic seam
    eng, params, s0 = build(pos, rng.normal(0, 2.0, pos.shape), gravity=(0, 0, -9.81e5), box=box, dt=2e-9,
                            chunk_steps=50)
    ref = one_device(eng, params, s0, 4, 50)
    slabs = slab_decomposition(eng, jax.devices()[:4])
    out["spheres"] = {4: compare(slabs, params, ref, 50)}
    out["sphere_contacts"] = int(ref[-1].contacts)

    # a blow-up: the same step and particle (the same engines, twice the speeds: no particle touches at the
    # start, so the state at t = 0 differs from s0 by its velocities only)
    fast = replace(s0, particles=replace(s0.particles, velocity=jnp.asarray(rng.normal(0, 4.0, pos.shape))))
    stops = {}
    for d in (0, 4):
        try:
            one_device(eng, params, fast, 4, 50) if d == 0 else compare(slabs, params, [fast] * 5, 50)
        except SimulationFailure as e:
            stops[d] = [e.step, e.particle, e.reason]
    out["failure"] = stops

    # cubes
    rng = np.random.default_rng(1)
    nx, nz, sp = 4, 8, 5.2e-6
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    pos = (g + 0.5) * sp + rng.uniform(-0.2, 0.2, g.shape) * 1e-6
    eng, params, s0 = build_superquadrics(pos, [1.5e-6, 1.5e-6, 1.5e-6, 8, 8],
                                          orientations=random_orientations(len(pos), rng),
                                          velocities=rng.normal(0, 0.3, pos.shape), gravity=(0, 0, -9.81e4),
                                          box=(nx * sp, nx * sp, nz * sp + 10e-6), dt=4.66e-8, shape_exponent=8,
                                          capacities=(1449, 10500), near_capacity=6317, chunk_steps=50)
    # ample capacities (3x those measured at the start): no regrowth rebuild shifts the one-device schedule
    ref = one_device(eng, params, s0, 4, 50)
    nudged = one_device(eng, params, replace(s0, particles=replace(s0.particles,
                                             velocity=s0.particles.velocity * (1 + 1e-15))), 4, 50)
    out["cube_roundoff_dx"] = max(float(np.abs(np.asarray(a.particles.position) - np.asarray(b.particles.position)).max())
                                  for a, b in zip(ref, nudged))
    out["cubes"] = {2: compare(slab_decomposition(eng, jax.devices()[:2]), params, ref, 50, lists=False)}  # 4: spheres
    out["cube_contacts"] = int(ref[-1].contacts)
    print(json.dumps(out))
''')


@pytest.fixture(scope="module")
def measured():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=1500, cwd=os.path.dirname(__file__))
    assert out.returncode == 0, out.stderr[-4000:]
    print(out.stdout.strip().splitlines()[-1])
    return json.loads(out.stdout.strip().splitlines()[-1])


pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("slabs")]


def test_a_sphere_column_on_4_devices_is_the_one_device_run(measured):
    assert measured["devices"] == 4 and measured["sphere_contacts"] > 100
    for d, rec in measured["spheres"].items():
        assert rec["same_pairs"] and rec["same_contacts"], (d, rec)
        assert rec["dx"] <= 1e-9 * R, (d, rec)
        assert rec["migrated"] > 0, (d, rec)  # particles were handed between devices inside the chunks
        assert rec["seam"] > 0, (d, rec)  # and crossed the periodic seam


def test_cubes_on_2_devices_stay_within_the_one_device_runs_round_off(measured):
    assert measured["cube_contacts"] > 10
    scatter = measured["cube_roundoff_dx"]
    for d, rec in measured["cubes"].items():
        assert rec["same_contacts"], (d, rec)
        assert rec["dx"] <= max(2.0 * scatter, 1e-9 * R), (d, rec, scatter)
        assert rec["migrated"] > 0, (d, rec)


def test_a_blow_up_stops_at_the_same_step_and_particle_on_four_devices(measured):
    stops = measured["failure"]
    assert "0" in stops and stops["0"] == stops["4"], stops


@pytest.mark.xdist_group("two_processes")  # needs no four-device measurement: any worker
def test_one_run_over_two_processes_is_the_one_device_run(tmp_path):
    from jaxdem.host.config import load_case
    from jaxdem.host.driver import run_batch
    from jaxdem.host.io import read_checkpoint
    import numpy as np
    one = tmp_path / "one"
    one.mkdir()
    run_batch([load_case(SMALL_CASE, is_text=True)], [str(one)], progress=False, devices=1)
    case = tmp_path / "case.toml"
    case.write_text(SMALL_CASE)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    out = tmp_path / "two"
    procs = [subprocess.Popen([sys.executable, "-m", "jaxdem.host.cli", "run", str(case), "--out", str(out),
                               "--no-progress", "--no-figures", "--coordinator", f"127.0.0.1:{port}",
                               "--num-processes", "2",
                               "--process-id", str(k)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for k in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    assert "summary:" in outs[0][0] and "summary:" not in outs[1][0]  # process 0 writes and reports
    summary = json.load(open(out / "summary.json"))
    assert summary["devices"] == 2 and summary["decomposition"] == "z-slabs" and summary["migrations"] > 0
    a = read_checkpoint(str(one / "checkpoint.h5"))[0]
    b = read_checkpoint(str(out / "checkpoint.h5"))[0]
    assert int(a.step) == int(b.step) and int(a.contacts) == int(b.contacts)
    assert np.abs(np.asarray(a.particles.position) - np.asarray(b.particles.position)).max() <= 1e-9 * R
