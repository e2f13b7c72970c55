"""Sorted-cell neighbour list: exact against brute force, memory independent of the column height."""
import importlib
import importlib.util
import sys
import types

import numpy as np
import pytest

import jaxdem  # noqa: F401
from jaxdem.device.domain import Domain
from jaxdem.device.neighbors import neighbor_list, remap_pair_history
from jaxdem.device.compiler import jit

R = 1.82e-6


def _brute_pairs(pos, active, dom, reach):
    n = len(pos)
    d = pos[None, :, :] - pos[:, None, :]
    d[..., 0] -= dom.lx * np.round(d[..., 0] / dom.lx)
    d[..., 1] -= dom.ly * np.round(d[..., 1] / dom.ly)
    if dom.periodic_z:
        d[..., 2] -= dom.height * np.round(d[..., 2] / dom.height)
    close = np.sum(d * d, axis=-1) < reach**2
    i, j = np.nonzero(np.triu(close, 1) & active[:, None] & active[None, :])
    return set(zip(i.tolist(), j.tolist()))


def _list_pairs(nbrs):
    n = nbrs.reference_position.shape[0]
    return {(int(i), int(j)) for i, j in zip(np.asarray(nbrs.i), np.asarray(nbrs.j)) if i < n}


@pytest.mark.parametrize("periodic_z, box", [(True, (20e-6, 20e-6, 20e-6)), (False, (12e-6, 30e-6, 50e-6)),
                                             (True, (11e-6, 11e-6, 25e-6))])
def test_list_equals_brute_force(periodic_z, box):
    rng = np.random.default_rng(3)
    dom = Domain(lx=box[0], ly=box[1], z_bottom=0.0, z_top=box[2], periodic_z=periodic_z)
    n = 150
    pos = rng.uniform([0, 0, 0], box, (n, 3))
    active = rng.uniform(size=n) > 0.2
    fns = neighbor_list(dom, cutoff=2 * R + 1e-6, skin=0.5e-6)
    nbrs = fns.allocate(pos, active)
    assert not bool(nbrs.did_overflow)
    got = _list_pairs(nbrs)
    assert int(nbrs.n_pairs) == len(got)
    assert got == _brute_pairs(pos, active, dom, fns.cutoff + fns.skin)
    assert all(i < j for i, j in got)


def test_overflow_is_flagged_not_silent():
    rng = np.random.default_rng(4)
    dom = Domain(lx=20e-6, ly=20e-6, z_bottom=0.0, z_top=20e-6, periodic_z=True)
    pos = rng.uniform(0, 20e-6, (300, 3))
    fns = neighbor_list(dom, cutoff=2 * R, skin=0.3e-6)
    full = fns.allocate(pos, np.ones(300, bool))
    build = jit(fns.build, static_argnums=(2, 3))
    *_, overflow = build(pos, np.ones(300, bool), full.capacity, full.candidate_capacity)
    assert not bool(overflow)
    *_, overflow = build(pos, np.ones(300, bool), 2, full.candidate_capacity)
    assert bool(overflow)
    need = int(jit(fns.build, static_argnums=(2, 3))(pos, np.ones(300, bool), full.capacity, 10 ** 6)[2])
    assert need == int(full.n_pairs)
    *_, overflow = build(pos, np.ones(300, bool), full.capacity, full.candidate_capacity // 4)
    assert bool(overflow)  # candidates cut short: flagged, though the pairs found fit


def test_memory_does_not_grow_with_empty_column_height():
    """A 20 x 20 x 13 333 cube-edge column costs what a short box costs for the same particles."""
    edge = 3e-6
    rng = np.random.default_rng(5)
    pos = rng.uniform([0, 0, 0], [20 * edge, 20 * edge, 30 * edge], (400, 3))
    act = np.ones(400, bool)
    sizes = []
    for height in (40 * edge, 13333 * edge):
        dom = Domain(lx=20 * edge, ly=20 * edge, z_bottom=0.0, z_top=height)
        fns = neighbor_list(dom, cutoff=2 * R + 1e-6, skin=0.7e-6)
        compiled = jit(fns.build, static_argnums=(2, 3)).lower(pos, act, 4000, 40000).compile()
        mem = compiled.memory_analysis()
        sizes.append(mem.temp_size_in_bytes + mem.output_size_in_bytes)
    assert sizes[1] == sizes[0]


def test_remap_keeps_history_of_surviving_pairs():
    from jaxdem.device.neighbors import NeighborList

    def nl(i, j):
        return NeighborList(i=np.array(i, np.int32), j=np.array(j, np.int32), n_pairs=len(i),
                            reference_position=np.zeros((4, 3)), reference_active=np.ones(4, bool),
                            did_overflow=False, n_builds=1, capacity=len(i), candidate_capacity=1)

    old = nl([0, 0, 1, 4], [1, 2, 3, 4])  # N = 4 padding
    new = nl([0, 0, 1, 2, 4], [2, 3, 3, 3, 4])
    hist = np.arange(4 * 3, dtype=float).reshape(4, 3) + 1
    out = np.asarray(remap_pair_history(old, new, hist))
    np.testing.assert_array_equal(out[0], hist[1])  # (0, 2) survived
    np.testing.assert_array_equal(out[1], 0)  # (0, 3) is new
    np.testing.assert_array_equal(out[2], hist[2])  # (1, 3) survived
    np.testing.assert_array_equal(out[3], 0)
    np.testing.assert_array_equal(out[4], 0)  # padding


@pytest.fixture(scope="module")
def jax_md_lists():
    """jax-md's ``partition`` and ``space`` modules, imported without the package's ``__init__`` where jax_md is
    not loaded yet: that imports every jax-md module (``rigid_body`` computes for 4-5 s at import here; the two
    modules alone take 0.05 s). The stand-in package entry is removed afterwards (the modules stay)."""
    spec = importlib.util.find_spec("jax_md")
    if spec is None:
        pytest.skip("jax-md (a dev dependency) is not installed")
    stand_in = "jax_md" not in sys.modules
    if stand_in:
        pkg = types.ModuleType("jax_md")
        pkg.__path__, pkg.__spec__ = list(spec.submodule_search_locations), spec
        sys.modules["jax_md"] = pkg
    try:
        yield importlib.import_module("jax_md.partition"), importlib.import_module("jax_md.space")
    finally:
        if stand_in:
            del sys.modules["jax_md"]


@pytest.mark.parametrize("box", [(20e-6, 20e-6, 20e-6), (11e-6, 13e-6, 25e-6)])
def test_list_equals_jax_md_partition(box, jax_md_lists):
    """The same pairs as jax-md's cell list (its OrderedSparse format: each pair once) in a fully
    periodic box, for a cut-off and a skin like a cube run's (2 r_b + D_max, 0.4 r)."""
    partition, space = jax_md_lists
    rng = np.random.default_rng(7)
    dom = Domain(lx=box[0], ly=box[1], z_bottom=0.0, z_top=box[2], periodic_z=True)
    n = 200
    pos = rng.uniform([0, 0, 0], box, (n, 3))
    cutoff, skin = 2 * 2.26e-6 + 1e-6, 0.4 * R
    ours = _list_pairs(neighbor_list(dom, cutoff=cutoff, skin=skin).allocate(pos, np.ones(n, bool)))
    displacement, _ = space.periodic(np.asarray(box))
    fn = partition.neighbor_list(displacement, np.asarray(box), cutoff, dr_threshold=skin,
                                 format=partition.NeighborListFormat.OrderedSparse, capacity_multiplier=2.0)
    md = fn.allocate(pos)
    assert not bool(md.did_buffer_overflow)
    i, j = np.asarray(md.idx)
    theirs = {(min(a, b), max(a, b)) for a, b in zip(i.tolist(), j.tolist()) if a < n and b < n}
    assert len(ours) > 200 and ours == theirs


@pytest.mark.slow  # a run of each list (not the fast tier)
def test_the_all_pairs_list_gives_the_cell_lists_run():
    """A few bodies with every pair listed (no cell search, nothing rebuilt) move as with the cell list:
    a cluster of 4 adhesive spheres colliding, 300 steps, positions equal to round-off."""
    from helpers import R, build, run_until
    rng = np.random.default_rng(3)
    pos = np.array([[20e-6, 20e-6, 20e-6], [20e-6 + 2.05 * R, 20e-6, 20e-6], [20e-6, 20e-6 + 2.05 * R, 20e-6],
                    [20e-6 + 1.0 * R, 20e-6 + 1.0 * R, 20e-6 + 1.9 * R]])
    vel = rng.normal(0.0, 0.5, pos.shape)
    ends = []
    for all_pairs in (False, True):
        sim, params, s = build(pos, vel, all_pairs=all_pairs, chunk_steps=100)
        assert (sim.neighbor_fns.build.__qualname__.startswith("all_pairs_list")) == all_pairs
        ends.append(run_until(sim, params, s, 300, chunk=100))
    a, b = ends
    assert int(a.contacts) == int(b.contacts) > 0
    np.testing.assert_allclose(np.asarray(b.particles.position), np.asarray(a.particles.position), rtol=0,
                               atol=1e-12 * R)
    np.testing.assert_allclose(np.asarray(b.particles.velocity), np.asarray(a.particles.velocity), rtol=1e-9,
                               atol=1e-12)
