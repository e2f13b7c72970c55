"""Bed analysis: profiles conserve volume, superquadric slabs, coordination, clusters, the bed."""
import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components
from scipy.special import gamma as G

import jaxdem  # noqa: F401
from jaxdem.analysis import (bed_mask, cluster_size_distribution, cluster_sizes, connected_components,
                             coordination_numbers, packing_profile)
from jaxdem.device.shapes.superquadric import superquadric_volume
from jaxdem.device.state import random_orientations

CUBE = (1.5e-6, 1.5e-6, 1.5e-6, 8.0, 8.0)


def test_profiles_integrate_to_the_total_particle_volume():
    rng = np.random.default_rng(0)
    lx = ly = 30e-6
    n = 300
    x = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(3e-6, 80e-6, n)])
    r = rng.uniform(1e-6, 2e-6, n)
    z, phi = packing_profile(x, r, lx, ly, 6e-6, 0.0, 90e-6)
    total = np.sum(phi) * lx * ly * 6e-6
    assert total == pytest.approx(np.sum(4 / 3 * np.pi * r**3), rel=1e-9)
    shape = np.tile(CUBE, (n, 1))
    shape[::3] = [1.82e-6, 1.82e-6, 1.82e-6, 2.0, 2.0]  # mixed: every third a sphere
    r_mixed = np.where(np.arange(n) % 3 == 0, 1.82e-6, 1.0)
    z, phi = packing_profile(x, r_mixed, lx, ly, 6e-6, 0.0, 90e-6, shape=shape,
                             orientation=random_orientations(n, rng))
    v_cube = float(superquadric_volume(*CUBE))
    expect = np.sum(np.where(np.arange(n) % 3 == 0, 4 / 3 * np.pi * 1.82e-6**3, v_cube))
    assert np.sum(phi) * lx * ly * 6e-6 == pytest.approx(expect, rel=1e-6)


def test_superquadric_slab_split_matches_the_cross_section_integral():
    """An axis-aligned n = 8 cube straddling slab edges: the quadrature split vs the integral of
    the superellipse area A(z) = 4ab s^(2/n) Gamma(1+1/n)^2 / Gamma(1+2/n), s = 1 - |z/c|^n."""
    a, _, c, n1, _ = CUBE
    zc = 4.1e-6
    edges_h = 2e-6
    z, phi = packing_profile(np.array([[5e-6, 5e-6, zc]]), [1.0], 10e-6, 10e-6, edges_h, 0.0, 8e-6,
                             shape=np.array([CUBE]), orientation=np.array([[1.0, 0, 0, 0]]))
    got = phi * 100e-12 * edges_h
    t = np.linspace(-c, c, 200001)
    area = 4 * a * a * np.clip(1 - np.abs(t / c) ** n1, 0, None) ** (2 / n1) * G(1 + 1 / n1) ** 2 / G(1 + 2 / n1)
    want = []
    for lo in np.arange(0.0, 8e-6, edges_h):
        m = (t + zc >= lo) & (t + zc < lo + edges_h)
        want.append(np.trapezoid(np.where(m, area, 0.0), t))
    want = np.array(want)
    assert np.sum(want) == pytest.approx(float(superquadric_volume(*CUBE)), rel=1e-4)
    np.testing.assert_allclose(got, want, atol=0.01 * np.sum(want))


def brute_force_coordination(x, r, lx, ly, tol):
    d = x[:, None, :] - x[None, :, :]
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    d[..., 1] -= ly * np.round(d[..., 1] / ly)
    dist = np.linalg.norm(d, axis=-1)
    touch = dist <= (r[:, None] + r[None, :]) * (1 + tol)
    np.fill_diagonal(touch, False)
    return touch.sum(axis=1)


def test_coordination_equals_a_brute_force_count_with_periodic_images():
    rng = np.random.default_rng(1)
    lx, ly = 20e-6, 16e-6
    x = np.column_stack([rng.uniform(0, lx, 400), rng.uniform(0, ly, 400), rng.uniform(0, 40e-6, 400)])
    r = rng.uniform(1.5e-6, 2.3e-6, 400)
    got = coordination_numbers(x, r, lx, ly, tolerance=1e-3)
    np.testing.assert_array_equal(got, brute_force_coordination(x, r, lx, ly, 1e-3))
    assert got.max() >= 4


@pytest.mark.parametrize("seed", range(5))
def test_cluster_labels_equal_scipy_connected_components(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 3000))
    e = int(rng.integers(0, 2 * n))
    edges = rng.integers(0, n, size=(e, 2))
    labels = connected_components(n, edges)
    k, ref = scipy_components(coo_matrix((np.ones(e), (edges[:, 0], edges[:, 1])), shape=(n, n)), directed=False)
    assert len(np.unique(labels)) == k
    # the same partition: a one-to-one map between our labels and scipy's
    pairs = np.unique(np.column_stack([labels, ref]), axis=0)
    assert len(pairs) == k
    assert np.all(labels <= np.arange(n)) and np.all(labels[labels] == labels)  # the smallest member
    sizes = cluster_sizes(labels)
    assert sizes.sum() == n and np.all(np.diff(sizes) <= 0)
    s, frac = cluster_size_distribution(sizes)
    size_of_each = np.bincount(labels)[labels]  # the size of every particle's cluster, counted directly
    for size, f in zip(s, frac):
        assert f == pytest.approx(np.mean(size_of_each == size), abs=1e-12)


def test_a_chain_on_the_plate_is_bed_a_floating_cluster_is_not():
    r = 1e-6
    chain = np.array([[5e-6, 5e-6, r + 2 * r * k] for k in range(5)])  # touching, standing on z = 0
    cluster = np.array([[5e-6, 5e-6, 30e-6], [5e-6 + 2 * r, 5e-6, 30e-6]])  # touching each other only
    lone = np.array([[9.5e-6, 9.5e-6, 2.5 * r]])  # near the bottom but not on it
    x = np.vstack([chain, cluster, lone])
    mask = bed_mask(x, np.full(len(x), r), 20e-6, 20e-6, 0.0, tolerance=0.05)
    np.testing.assert_array_equal(mask, [True] * 5 + [False, False, False])


@pytest.mark.parametrize("shape", ["sphere", "cube"])
def test_robust_bed_of_a_uniform_lattice_is_its_height_and_packing(shape):
    """Particles on a simple cubic lattice, L layers standing on z = 0: a uniform bed of height
    L x spacing and packing V_particle / spacing^3."""
    from jaxdem.analysis.packing_profile import robust_bed
    from jaxdem.device.shapes.superquadric import superquadric_volume
    a, n_xy, layers = 1.5e-6, 5, 20
    d = 2 * a  # touching neighbours
    g = np.arange(n_xy) * d + a
    X, Y, Z = np.meshgrid(g, g, np.arange(layers) * d + a, indexing="ij")
    pos = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    n = len(pos)
    if shape == "sphere":
        kw, v = {}, 4 / 3 * np.pi * a**3
    else:
        kw = {"shape": np.tile([a, a, a, 8.0, 8.0], (n, 1)), "orientation": np.tile([1.0, 0, 0, 0], (n, 1))}
        v = float(superquadric_volume(a, a, a, 8.0, 8.0))
    h, phi = robust_bed(pos, np.full(n, a), n_xy * d, n_xy * d, **kw)
    assert h == pytest.approx(layers * d, rel=0.01)
    assert phi == pytest.approx(v / d**3, rel=0.01)


def _deposit(pos, xy, r, box):
    """Ballistic deposition: a sphere dropped at xy sticks where it first touches the floor or
    another sphere (periodic in x and y): the loose bed of particles that stick on contact."""
    z = r
    if len(pos):
        d = pos[:, :2] - xy
        d -= box * np.round(d / box)
        h2 = np.sum(d * d, axis=1)
        near = h2 < 4 * r * r
        if near.any():
            z = max(z, float(np.max(pos[near, 2] + np.sqrt(4 * r * r - h2[near]))))
    return np.vstack([pos, [[xy[0], xy[1], z]]])


def test_one_particle_on_a_deposited_bed_moves_the_robust_measure_by_under_2_percent():
    from jaxdem.analysis.packing_profile import bed_height, robust_bed
    rng = np.random.default_rng(1)
    r, box, n = 1.82e-6, 24e-6, 150
    pos = np.zeros((0, 3))
    for _ in range(n):
        pos = _deposit(pos, rng.uniform(0, box, 2), r, box)
    h, phi = robust_bed(pos, r, box, box)
    assert 0.1 < phi < 0.3 and bed_height(pos, r) > h  # loose, and the highest top sticks out
    top = pos[np.argmax(pos[:, 2])]
    for k in range(10):  # one more particle, first right on the highest one, then anywhere
        more = _deposit(pos, top[:2] if k == 0 else rng.uniform(0, box, 2), r, box)
        h2, phi2 = robust_bed(more, r, box, box)
        assert abs(h2 / h - 1) < 0.02 and abs(phi2 / phi - 1) < 0.02
        if k == 0:
            assert bed_height(more, r) - bed_height(pos, r) == pytest.approx(2 * r)  # the paper's: a diameter


def test_seed_comparison_verdicts_follow_the_difference_against_two_standard_errors():
    from jaxdem.analysis.seed_statistics import (INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED, claim_verdict,
                                                 difference, mean_sem)
    a, b = [0.305, 0.262, 0.278], [0.259, 0.288, 0.317]
    ma, sa = mean_sem(a)
    assert ma == pytest.approx(np.mean(a), abs=1e-15) and sa == pytest.approx(np.std(a, ddof=1) / np.sqrt(3))
    d, se = difference(ma, sa, *mean_sem(b))
    assert d == pytest.approx(np.mean(b) - np.mean(a)) and se == pytest.approx(np.hypot(sa, mean_sem(b)[1]))
    assert claim_verdict("same", d, se) == REPRODUCED  # +0.006 against 2 x 0.021
    assert claim_verdict("lower", d, se) == INCONCLUSIVE
    assert claim_verdict("lower", -0.10, 0.02) == REPRODUCED and claim_verdict("higher", -0.10, 0.02) == NOT_REPRODUCED
    assert claim_verdict("same", 0.05, 0.02) == NOT_REPRODUCED
    assert claim_verdict("same", 0.0, mean_sem([0.3])[1]) == INCONCLUSIVE  # one seed: no standard error
    with pytest.raises(ValueError, match="claim 'equal' is not allowed: one of same, higher, lower"):
        claim_verdict("equal", 0.0, 1.0)


def test_profile_slope_reads_a_graded_bed_and_leaves_out_the_partly_filled_top():
    """A bed of sphere layers on a square lattice whose spacing grows with height (denser at the bottom)
    has a negative slope; the uniform lattice a flat profile; the slope is that of the slabs wholly
    inside the robust bed height, whatever the top slab holds."""
    from jaxdem.analysis.packing_profile import profile_slope, robust_bed
    a, layers, n_xy = 1.5e-6, 16, 8
    box = n_xy * 2 * a

    def bed(graded):
        pos, z = [], a
        for k in range(layers):
            n = n_xy if not graded or k < layers // 2 else n_xy // 2  # half the spheres in the upper half
            g = (np.arange(n) + 0.5) * box / n
            X, Y = np.meshgrid(g, g, indexing="ij")
            pos.append(np.column_stack([X.ravel(), Y.ravel(), np.full(n * n, z)]))
            z += 2 * a
        return np.vstack(pos)

    slab = 6e-6
    for graded in (False, True):
        x = bed(graded)
        z, phi = packing_profile(x, a, box, box, slab)
        h, _ = robust_bed(x, np.full(len(x), a), box, box)
        slope = profile_slope(z, phi, h)
        if graded:
            assert slope < 0 and slope * h < -0.1  # from ~0.52 at the bottom to ~0.13 at the top
        else:
            assert abs(slope * h) < 0.01
    # exact on a linear profile, the top slab (beyond the height) ignored
    centres = (np.arange(6) + 0.5) * slab
    phi = 0.4 - 5e3 * centres
    phi[-1] = 0.02  # the partly filled top
    assert profile_slope(centres, phi, 5 * slab) == pytest.approx(-5e3, rel=1e-9)
    assert math.isnan(profile_slope(centres, phi, 1.5 * slab))  # one slab inside: no slope
