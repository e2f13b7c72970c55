"""Many-particle invariants: momentum, neighbour-list overflow recovery, rebuild frequency, a failed state kept."""
import jax
import numpy as np

from helpers import R, build, head_on_pair, run_until
from jaxdem.device.domain import Domain
from jaxdem.host.insertion import random_positions
from jaxdem.device.materials import Material
from jaxdem.device.step import STATUS_OVERLAP

BOX = 30e-6


def _gas(n=60, seed=1, sigma=0.3):
    rng = np.random.default_rng(seed)
    dom = Domain(lx=BOX, ly=BOX, z_bottom=0.0, z_top=BOX, periodic_z=True)
    pos = random_positions(dom, n, R, 0.0, BOX, rng)
    vel = rng.normal(0.0, sigma, (n, 3))
    vel -= vel.mean(axis=0)
    return pos, vel


def test_momentum_is_conserved_in_a_fully_periodic_box():
    pos, vel = _gas()
    sim, params, s = build(pos, vel, model="jkr+vdw", material=Material(surface_energy=0.004),
                           box=(BOX, BOX, BOX), periodic_z=True, dt=4e-9, chunk_steps=1000)
    p0 = np.asarray(s.particles.mass)[:, None] * np.asarray(s.particles.velocity)
    s = run_until(sim, params, s, 3000, chunk=1000)
    assert int(s.neighbors.n_builds) > 2 and int(s.contacts) > 0
    p1 = np.asarray(s.particles.mass)[:, None] * np.asarray(s.particles.velocity)
    scale = np.abs(p0).sum()
    np.testing.assert_allclose(p1.sum(axis=0), p0.sum(axis=0), atol=1e-12 * scale)


def _final(capacity_factor=1.25, skin=0.3 * R, n_steps=1500, capacities=(None, None)):
    pos, vel = _gas(seed=2)
    sim, params, s = build(pos, vel, model="jkr+vdw", material=Material(surface_energy=0.004),
                           box=(BOX, BOX, BOX), periodic_z=True, dt=4e-9, skin=skin,
                           capacity_factor=capacity_factor, capacities=capacities, chunk_steps=500)
    return s.neighbors.capacity, run_until(sim, params, s, n_steps, chunk=500)


def test_overflow_recovery_matches_a_run_with_ample_capacity():
    _, small = _final(capacity_factor=1.0, capacities=(2, 2))
    big_capacity, big = _final(capacity_factor=4.0)
    assert small.neighbors.capacity > 2, "the tight run (2 slots asked for) should have overflowed and grown"
    assert big.neighbors.capacity == big_capacity, "the ample run should not have grown"
    np.testing.assert_allclose(np.asarray(small.particles.position), np.asarray(big.particles.position),
                               rtol=0, atol=1e-9 * R)
    np.testing.assert_allclose(np.asarray(small.particles.velocity), np.asarray(big.particles.velocity),
                               rtol=1e-6, atol=1e-9)


def test_overflow_mid_run_is_redone_from_the_chunk_start():
    pos, vel = _gas(seed=2)
    sim, params, s = build(pos, vel, model="jkr+vdw", material=Material(surface_energy=0.004),
                           box=(BOX, BOX, BOX), periodic_z=True, dt=4e-9, skin=0.3 * R, chunk_steps=500)
    exact = int(s.neighbors.n_pairs)  # no margin at all: the first new pair overflows
    sim_t, params, tight = build(pos, vel, model="jkr+vdw", material=Material(surface_energy=0.004),
                                 box=(BOX, BOX, BOX), periodic_z=True, dt=4e-9, skin=0.3 * R, capacities=(exact, None),
                                 chunk_steps=500)
    assert tight.neighbors.capacity == exact
    ample_capacity = s.neighbors.capacity
    tight = run_until(sim_t, params, tight, 1500, chunk=500)
    ample = run_until(sim, params, s, 1500, chunk=500)
    assert tight.neighbors.capacity > exact and ample.neighbors.capacity == ample_capacity  # only the tight one grew
    np.testing.assert_allclose(np.asarray(tight.particles.position), np.asarray(ample.particles.position),
                               rtol=0, atol=1e-9 * R)


def test_rebuild_frequency_does_not_change_results():
    _, a = _final(skin=0.15 * R)
    _, b = _final(skin=0.6 * R)
    assert int(a.neighbors.n_builds) > int(b.neighbors.n_builds)
    np.testing.assert_allclose(np.asarray(a.particles.position), np.asarray(b.particles.position),
                               rtol=0, atol=1e-9 * R)
    np.testing.assert_allclose(np.asarray(a.particles.velocity), np.asarray(b.particles.velocity),
                               rtol=1e-6, atol=1e-9)


def test_tangential_history_survives_rebuilds():
    """A sliding, sticking contact keeps its spring through forced rebuilds."""
    mat = Material(surface_energy=0.004)
    pos = [[10e-6, 10e-6, 10e-6], [10e-6 + 2 * R - 2e-8, 10e-6, 10e-6]]
    vel = [[0, -0.01, 0], [0, 0.01, 0]]
    sim, params, s = build(pos, vel, model="jkr", material=mat, box=(BOX, BOX, BOX), periodic_z=True,
                           dt=2e-9, skin=0.3 * R, chunk_steps=200)
    s = run_until(sim, params, s, 200)
    xi = np.asarray(s.tangential)
    assert np.abs(xi).max() > 0
    s2 = sim.reallocate(s, grow=2.0)
    assert s2.neighbors.capacity > s.neighbors.capacity
    slot = lambda nb: int(np.argmax((np.asarray(nb.i) == 0) & (np.asarray(nb.j) == 1)))  # noqa: E731
    np.testing.assert_array_equal(np.asarray(s2.tangential)[slot(s2.neighbors)], xi[slot(s.neighbors)])
    assert np.abs(xi[slot(s.neighbors)]).max() > 0


def test_a_failed_state_stays_frozen_for_the_rest_of_the_chunk():
    """Once a step fails (here: an overlap beyond 1 % of the radius), every later step of the chunk
    leaves the whole state as the failing step left it, so the host sees that step and particle."""
    sim, params, s = head_on_pair(2.0, model="jkr", material=Material(youngs_modulus=5e6), dt=2e-9,
                                  max_overlap_fraction=0.01)
    failed = sim.run_chunk(s, params, 100)
    assert int(failed.status) == STATUS_OVERLAP
    assert 0 < int(failed.failed_step) < 100 and int(failed.step) == int(failed.failed_step)
    assert int(failed.failed_particle) in (0, 1)
    again = sim.run_chunk(failed, params, 100)
    for a, b in zip(jax.tree.leaves(failed), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
