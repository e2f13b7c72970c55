"""Compilation: capacities on a geometric ladder, the per-user persistent cache, and the compile counts
summary.json reports (a second identical run loads its step instead of compiling it)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxdem.device.neighbors import capacity_bucket
from jaxdem.host.compilation import default_cache_dir, use_persistent_cache

from helpers import SMALL_CASE


def test_capacity_ladder_holds_every_need_with_at_most_9_percent_margin():
    n = np.arange(1, 200_001)
    b = np.array([capacity_bucket(int(k)) for k in n])
    assert np.all(b >= n) and np.all(np.diff(b) >= 0)  # holds it; never smaller for a larger need
    assert all(capacity_bucket(int(v)) == v for v in np.unique(b))  # a bucket is its own bucket
    big = n >= 64
    assert np.max(b[big] / n[big]) < 2 ** 0.125 + 1e-3  # eight buckets per doubling
    rungs = np.unique(b[(n > 1024) & (n <= 2048)])
    assert len(rungs) == 8 and rungs[0] == 1117 and rungs[-1] == 2048
    assert [capacity_bucket(k) for k in (9, 17, 33, 100)] == [9, 18, 35, 108]


def test_the_compile_options_follow_the_emitters_choice_and_nested_programs_take_none(monkeypatch):
    import jax
    from jaxdem.device.compiler import CPU_OPTIONS, compiler_options, jit, xla_defaults
    llvm = dict(CPU_OPTIONS)  # this CPU's jaxlib accepts the option (else jaxdem gives none)
    for mode, plain, family_prefers_xla in (("auto", llvm, {}), ("llvm", llvm, llvm), ("xla", {}, {})):
        monkeypatch.setenv("JAXDEM_XLA_EMITTERS", mode)
        assert compiler_options() == plain and compiler_options(True) == family_prefers_xla, mode
    monkeypatch.setenv("JAXDEM_XLA_EMITTERS", "llvm")
    with xla_defaults():
        assert compiler_options() == {}
    twice = jit(lambda x: 2.0 * x)
    assert float(twice(1.5)) == 3.0
    # inside another trace it is a plain jit (JAX takes compile options for a top-level program only)
    assert float(jax.jit(lambda x: twice(x) + 1.0)(1.5)) == 4.0 and float(jax.grad(twice)(1.5)) == 2.0
    monkeypatch.setenv("JAXDEM_XLA_EMITTERS", "fast")
    with pytest.raises(ValueError, match="JAXDEM_XLA_EMITTERS = 'fast' is not allowed; allowed: auto, llvm, xla"):
        compiler_options()


def test_persistent_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    import jax
    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    try:
        monkeypatch.setenv("JAXDEM_CACHE_DIR", "off")
        assert use_persistent_cache() is None
        monkeypatch.setenv("JAXDEM_CACHE_DIR", str(tmp_path / "c"))
        assert use_persistent_cache() == str(tmp_path / "c") and os.path.isdir(tmp_path / "c")
        monkeypatch.delenv("JAXDEM_CACHE_DIR")
        assert use_persistent_cache() == str(tmp_path / "c")  # one JAX was given is kept
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        assert default_cache_dir() == str(tmp_path / "xdg" / "jaxdem" / "xla")
    finally:  # the suite's own cache settings back for the tests after this one
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])


@pytest.mark.xdist_group("subprocess")
def test_a_second_identical_run_loads_its_compiled_step(tmp_path):
    """Two `jaxdem run` processes of one case with one (empty, private) cache directory: the first
    compiles the chunk, the second compiles no chunk and loads programs from the cache."""
    case = tmp_path / "small.toml"
    case.write_text(SMALL_CASE.replace("snapshots = 2", "snapshots = 0"))
    env = dict(os.environ, JAXDEM_CACHE_DIR=str(tmp_path / "cache"))
    summaries = []
    for k in (1, 2):
        out = tmp_path / f"run{k}"
        r = subprocess.run([sys.executable, "-m", "jaxdem.host.cli", "run", str(case), "--out", str(out),
                            "--no-progress", "--no-figures"], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        summaries.append(json.load(open(out / "summary.json")))
    first, second = summaries
    assert first["chunk_compiles"] == 1 and first["compiles"] > 0 and first["compile_s"] > 0
    assert second["chunk_compiles"] == 0 and second["compile_cache_hits"] >= 1
    assert second["compile_s"] < 0.5 * first["compile_s"]
    assert second["steps"] == first["steps"] and second["contacts"] == first["contacts"]  # the same run



@pytest.mark.parametrize("kind", ["at_once", "stream"])
def test_the_first_allocation_holds_the_bed_of_all_particles_whatever_the_insertion(kind):
    """Sized for its sparse start, an at-once pour listed a handful of pairs and grew 1.5x at each
    overflow as its bed formed (12 chunk recompiles in a mini 4_1_2 run); now, as a stream run, its
    first pair list and cell-search candidates hold the bed of all particles at a solid fraction of 0.3."""
    from jaxdem.host.case_engine import build
    from jaxdem.host.config import load_case
    from jaxdem.host.initial_state import candidate_capacity_of, initial_state_of, pair_capacity_of, params_of
    case = load_case(SMALL_CASE + f'kind = "{kind}"\n' + ("mass_flow_rate = 1.0e-9\n" if kind == "stream" else ""),
                     is_text=True)
    engine = build(case)
    state = initial_state_of(case, engine, params_of(case))
    nbrs = state.neighbors
    assert nbrs.capacity >= pair_capacity_of(case) and nbrs.candidate_capacity >= candidate_capacity_of(case, engine)
    assert int(nbrs.n_pairs) < 0.2 * nbrs.capacity  # the start lists far fewer pairs than the bed will


def test_the_forces_at_t0_from_the_chunk_program_are_the_force_pass_and_compile_nothing_more():
    """``Engine.initial_state(chunk_steps=n)``: the forces at t = 0 from the chunk's own program (a step of
    dt = 0) for spheres in contact with each other and the floor (JKR + vdW, sliding): forces, torques, counts
    and wall forces bit for bit those of the force pass, no force pass compiled, and the chunks after it
    compile nothing more; three chunks later both states are bit for bit the same."""
    import jax
    from jaxdem.device.shapes.sphere import make_spheres
    from jaxdem.device.materials import Material
    from jaxdem.host.compilation import CHUNK_NAME, compile_log
    from helpers import R, build
    rng = np.random.default_rng(3)
    pos = np.array([[10e-6, 10e-6, R - 2e-9], [10e-6 + 2 * R - 4e-9, 10e-6, R - 1e-9], [10e-6, 10e-6 + 2 * R - 3e-9, R],
                    [10e-6 + R, 10e-6 + R, 2.6 * R], [25e-6, 25e-6, 8e-6]])
    vel = rng.normal(0, 0.3, pos.shape)
    sim, params, by_pass = build(pos, vel, gravity=(0, 0, -9.81e3), capacities=(16, 8))
    log = compile_log()
    mark = log.mark()
    by_chunk = sim.initial_state(make_spheres(pos, R, Material().density, velocity=vel), params, 16, 8,
                                 chunk_steps=50)
    for _ in range(3):
        by_chunk = sim.advance(by_chunk, params, 50)
    names = [r[0] for r in log.records[mark:]]
    assert not [n for n in names if "force_pass" in n] and sum(CHUNK_NAME in n for n in names) <= 1, names
    first = sim.initial_state(make_spheres(pos, R, Material().density, velocity=vel), params, 16, 8, chunk_steps=50)
    assert int(first.contacts) >= 2 and int(first.wall_contacts) >= 2 and int(first.step) == 0
    for a, b in ((first.particles.force, by_pass.particles.force), (first.particles.torque, by_pass.particles.torque),
                 (first.wall_force, by_pass.wall_force), (first.contacts, by_pass.contacts),
                 (first.max_overlap_ratio, by_pass.max_overlap_ratio), (first.particles.position, pos),
                 (first.particles.velocity, vel)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for _ in range(3):
        by_pass = sim.advance(by_pass, params, 50)
    for a, b in zip(jax.tree.leaves(by_chunk), jax.tree.leaves(by_pass)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_batch_takes_its_forces_at_t0_from_its_chunk_as_each_member_would_alone():
    """``engine.forces_by_chunk`` over a vmapped batch of 2 members (the driver's sweeps): each member's counts
    those of its own force pass and its forces, torques and wall forces at t = 0 too, to the round-off of the
    vectorised sums (measured: 1.6e-15 relative)."""
    import dataclasses
    from jaxdem.device.engine import forces_by_chunk, make_engine, stack
    from jaxdem.device.shapes.sphere import make_spheres
    from jaxdem.device.materials import Material
    from helpers import R, build
    pos = np.array([[10e-6, 10e-6, R - 2e-9], [10e-6 + 2 * R - 4e-9, 10e-6, R - 1e-9], [25e-6, 25e-6, 8e-6]])
    vel = np.random.default_rng(4).normal(0, 0.3, pos.shape)
    single, params, _ = build(pos, vel, gravity=(0, 0, -9.81e3), capacities=(16, 8))
    batch = make_engine(single.domain, single.model, max_radius=R, d_max=single.d_max, skin=single.skin,
                        batch_size=2)
    members = [make_spheres(pos, R, Material().density, velocity=v) for v in (vel, -vel)]
    alone = [single.initial_state(m, params, 16, 8) for m in members]
    states = forces_by_chunk(batch, [batch.initial_state(m, params, 16, 8, forces=False) for m in members],
                             stack([params, dataclasses.replace(params)]), 20)
    for a, b in zip(states, alone):
        assert int(a.step) == 0 and int(a.contacts) >= 1
        assert (int(a.contacts), int(a.wall_contacts)) == (int(b.contacts), int(b.wall_contacts))
        np.testing.assert_array_equal(np.asarray(a.particles.position), pos)
        for x, y in ((a.particles.force, b.particles.force), (a.particles.torque, b.particles.torque),
                     (a.wall_force, b.wall_force)):
            y = np.asarray(y)
            np.testing.assert_allclose(np.asarray(x), y, rtol=0, atol=1e-13 * np.abs(y).max())
    assert not np.array_equal(np.asarray(states[0].particles.force), np.asarray(states[1].particles.force))
