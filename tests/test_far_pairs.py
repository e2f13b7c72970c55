"""Gap bounds of superquadric pairs and the retirement of pairs certainly out of range."""
import math

import jax
import jax.numpy as jnp
import numpy as np

from helpers import build_superquadrics
from jaxdem.device.contact.force_model import interaction_range
from jaxdem.device.shapes.superquadric import (CLEARANCE_SAFETY, MID_CLEARANCE, MIDWAY_STATE, obb_gap, quaternion_to_matrix,
                                                  superquadric_pair)
from jaxdem.device.domain import Domain
from jaxdem.host.insertion import random_positions
from jaxdem.device.integrate import surface_motion_bound
from jaxdem.device.quaternion import rotation_angle
from jaxdem.device.materials import Material, rayleigh_time
from jaxdem.device.shapes.superquadric import bounding_radius, volume_equivalent_radius
from jaxdem.device.state import random_orientations
from jaxdem.device.compiler import jit

A = 1.5e-6
CUBE = jnp.array([A, A, A, 8.0, 8.0])
RB = float(bounding_radius(A, A, A, 8.0, 8.0))
IDENT = jnp.array([1.0, 0.0, 0.0, 0.0])


def _random_pairs(p, seed, lo, hi):
    rng = np.random.default_rng(seed)
    qa, qb = jnp.asarray(random_orientations(p, rng)), jnp.asarray(random_orientations(p, rng))
    n = rng.normal(size=(p, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return qa, qb, jnp.asarray(n * rng.uniform(lo, hi, p)[:, None])


def _solve(d, qa, qb, reach=1e-6):
    p = d.shape[0]
    sh, rb = jnp.tile(CUBE, (p, 1)), jnp.full(p, RB)
    return jit(superquadric_pair, static_argnames=("exponent", "max_iterations"))(
        d, qa, sh, rb, qb, sh, rb, reach, jnp.zeros((p, MIDWAY_STATE)), max_iterations=40, exponent=8)


def test_box_gap_is_exact_for_aligned_boxes_and_a_lower_bound_otherwise():
    """Face to face the separating-axis gap is the distance; for random separated cubes it never
    exceeds the distance between the two surface points the midway solve finds (>= the true
    distance), and it is <= 0 for overlapping ones."""
    half = jnp.array([[1.0, 2.0, 3.0]])
    R = quaternion_to_matrix(IDENT[None])
    for axis, extent in ((0, 2.0), (1, 4.0), (2, 6.0)):
        d = jnp.zeros((1, 3)).at[0, axis].set(extent + 0.37)
        np.testing.assert_allclose(float(obb_gap(d, R, half, R, half)[0]), 0.37, rtol=1e-12)
    qa, qb, d = _random_pairs(4000, 1, 3.0e-6, 5.5e-6)
    Ra, Rb = quaternion_to_matrix(qa), quaternion_to_matrix(qb)
    box = np.asarray(obb_gap(d, Ra, jnp.tile(CUBE[:3], (4000, 1)), Rb, jnp.tile(CUBE[:3], (4000, 1))))
    g, _, conv, _ = _solve(d, qa, qb, reach=3e-6)
    ov, ok = np.asarray(g.overlap), np.asarray(conv) & (np.asarray(g.overlap) > -0.5)
    assert ok.mean() > 0.99
    apart = ok & (ov < 0)
    assert np.all(box[apart] <= -ov[apart] + 1e-15)  # the bound holds
    assert np.all(box[ok & (ov > 0)] <= 0.0)  # overlapping bodies: overlapping boxes
    sep = ok & (ov < -1e-7)
    assert np.median(box[sep] / -ov[sep]) > 0.5  # and it is not vacuous


def test_clearance_is_a_lower_bound_of_the_gap_and_tight_face_to_face():
    """The stored clearance (bounding spheres, boxes, midway level t*) is at most the distance of the
    two surface points on the midway normal, <= 0 in contact, and CLEARANCE_SAFETY x the gap for
    parallel faces."""
    for gap in (0.3e-6, 1.2e-6):  # face to face, turned about the common normal (boxes see a smaller gap)
        q = jnp.array([math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)])
        _, warm, conv, _ = _solve(jnp.array([[0.0, 0.0, 2 * A + gap]]), IDENT[None], q[None])
        assert bool(conv[0])
        np.testing.assert_allclose(float(warm[0, -1]), CLEARANCE_SAFETY * gap, rtol=1e-6)
    qa, qb, d = _random_pairs(4000, 2, 3.0e-6, 5.5e-6)
    g, warm, conv, _ = _solve(d, qa, qb, reach=3e-6)
    ov, clear = np.asarray(g.overlap), np.asarray(warm[:, -1])
    ok = np.asarray(conv) & (ov > -0.5)
    apart = ok & (ov < 0)
    assert np.all(clear[apart] <= -ov[apart] + 1e-15)
    assert np.all(clear[ok & (ov > 0)] <= 0.0)
    sep = ok & (ov < -1e-7)
    assert np.median(clear[sep] / -ov[sep]) > 0.7


def test_rotation_angle_and_surface_motion_bound():
    """The angle between two orientations (small and large) and the motion bound |dx| + theta R_b."""
    rng = np.random.default_rng(5)
    q0 = jnp.asarray(random_orientations(3, rng))
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    for theta in (1e-9, 1e-4, 2.5):
        dq = jnp.asarray(np.concatenate([[math.cos(theta / 2)], math.sin(theta / 2) * axis]))
        q1 = jax.vmap(lambda q: jnp.array([  # dq * q (lab-frame rotation of q)
            dq[0] * q[0] - dq[1:] @ q[1:], *(dq[0] * q[1:] + q[0] * dq[1:] + jnp.cross(dq[1:], q[1:]))]))(q0)
        np.testing.assert_allclose(np.asarray(rotation_angle(q0, q1)), theta, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(np.asarray(rotation_angle(q0, -q1)), theta, rtol=1e-9, atol=1e-15)  # -q: same rotation
        bound = surface_motion_bound(jnp.array([[3e-9, 4e-9, 0.0]] * 3), q0, q1, jnp.full(3, RB))
        np.testing.assert_allclose(np.asarray(bound), 5e-9 + theta * RB, rtol=1e-9)


def test_retired_pairs_are_out_of_range_and_the_forces_are_those_of_solving_every_pair():
    """A fast, spinning cube gas (JKR + vdW, rebuilds): after 300 steps every pair the force pass
    retires is farther apart than D_max, and the forces and torques equal those with every listed
    pair solved."""
    rng = np.random.default_rng(6)
    n, phi, mat = 120, 0.15, Material(surface_energy=0.004)
    r_eq = float(volume_equivalent_radius(A, A, A, 8.0, 8.0))
    L = (n * 4 / 3 * np.pi * r_eq**3 / phi) ** (1 / 3)
    dom = Domain(lx=L, ly=L, z_bottom=0.0, z_top=L, periodic_z=True)
    pos = random_positions(dom, n, RB, 0.0, L, rng)
    vel = rng.normal(0.0, 0.3, (n, 3))
    spin = rng.normal(0.0, 1e5, (n, 3))
    dt = 0.2 * rayleigh_time(r_eq, mat.density, mat.youngs_modulus, mat.poisson_ratio)
    sim, params, s = build_superquadrics(pos, CUBE, orientations=random_orientations(n, rng), velocities=vel,
                                         angular_velocities=spin, material=mat, dt=dt, box=(L, L, L),
                                         periodic_z=True, skin=0.4 * r_eq, shape_exponent=8,
                                         near_capacity=3 * n)
    s = sim.advance(s, params, 300)
    assert int(s.status) == 0 and int(s.neighbors.n_builds) > 3
    reach = interaction_range(sim.model, sim.d_max)
    nb, p = s.neighbors, s.particles
    valid = np.asarray(nb.i) < n
    i, j = np.where(valid, nb.i, 0), np.where(valid, nb.j, 0)
    d = sim.domain.displacement(p.position[i], p.position[j])
    within = valid & (np.linalg.norm(np.asarray(d), axis=1) < 2 * RB + reach)
    retired = within & (np.asarray(s.pair_state[:, MID_CLEARANCE]) > reach)
    assert retired.sum() > 0.2 * within.sum()  # the test has pairs to check
    g, _, conv, _ = _solve(d, p.orientation[i], p.orientation[j], reach=3e-6)
    true_overlap = np.asarray(g.overlap)
    assert np.all(np.asarray(conv)[retired])
    assert np.all(true_overlap[retired] < -reach)
    assert np.sum(retired & (true_overlap > -2 * reach)) > 0  # some are retired just beyond the range

    def forces(pair_state):  # the engine's own force pass (every listed pair a candidate unless retired)
        return sim._forces(p, nb.i, nb.j, s.tangential, s.wall_tangential, pair_state, params)

    fr = forces(s.pair_state)
    full = forces(s.pair_state.at[:, MID_CLEARANCE].set(0.0))  # nothing retired: every pair in range solved
    assert int(fr.pair_stats.near) < int(full.pair_stats.near) == int(within.sum())
    scale = float(jnp.max(jnp.abs(full.force)))
    np.testing.assert_allclose(np.asarray(fr.force), np.asarray(full.force), rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(np.asarray(fr.torque), np.asarray(full.torque), rtol=0,
                               atol=1e-9 * float(jnp.max(jnp.abs(full.torque))))
    assert int(fr.contacts) == int(full.contacts) > 0
